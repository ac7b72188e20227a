"""Safety: the scene, the collision model, safe sample selection and traversal plans."""
