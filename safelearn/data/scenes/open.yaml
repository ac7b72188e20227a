# The same arm and tool with nothing around but the deck it stands on: no rack, no walls.
# For comparison with station_rack.yaml (what the safety constraints cost).
name: open
description: the arm on its deck, no rack and no module walls
base: {xyz_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}
home_deg:                          # rest pose per robot (others use their robot file's home)
  puma560: [-40, -150, -30, -20, 10, -10]   # folded away from the rack
margin_mm: 10
drift_prior: {encoder_deg: 0.5, twist_deg: 0.3, length_mm: 2.0, transmission_deg: 0.15,
              tool_mm: 2.0, sigmas: 3}
tool:
  tcp_mm: [0, 0, 120]
  shapes:
    - {name: palm, shape: box, size_mm: [40, 90, 70], xyz_mm: [0, 0, 55]}
    - {name: finger_left, shape: box, size_mm: [8, 60, 30], xyz_mm: [-6, 0, 105]}
    - {name: finger_right, shape: box, size_mm: [8, 60, 30], xyz_mm: [6, 0, 105]}
    - {name: card, shape: box, size_mm: [2, 80, 100], xyz_mm: [0, 0, 160]}
obstacles:
  - {name: deck, shape: box, size_mm: [2600, 2200, 50], xyz_mm: [0, 0, -695]}
