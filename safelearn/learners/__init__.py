"""IK learners: the paper's direct ("standard") control and the cross-point decomposition."""
