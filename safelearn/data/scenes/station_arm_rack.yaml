# The station module of a floor-mounted station_arm (robots/station_arm.yaml) and the
# electronics card rack it serves: the arm is larger than the PUMA, so its module is too.
# Module frame = the arm's DH frame 0 turned to face +y (the rack), on the deck (z = 0);
# lengths mm, angles deg. The rack stands 1.3 m in front of the arm, its slots 0.8 m above
# the deck, where the arm inserts a card with its forearm level (all 16 tasks inside the
# arm's workspace box: `safelearn check-scene station_arm_rack --robot station_arm`).
name: station_arm_rack
description: station module with an 8-slot card rack facing a floor-mounted station_arm
base: {xyz_mm: [0, 0, 0], rpy_deg: [0, 0, 90]}
home_deg:                          # rest pose per robot (others use their robot file's home)
  station_arm: [0, 0, -30, 0, 60, 0]
margin_mm: 10                      # global clearance margin
drift_prior:                       # the deformation prior the margins must cover
  encoder_deg: 0.5                 # 1 sigma encoder offset per joint
  twist_deg: 0.3                   # 1 sigma DH twist error
  length_mm: 2.0                   # 1 sigma DH length error (a and d)
  transmission_deg: 0.15           # largest cyclic gear error
  tool_mm: 2.0                     # 1 sigma tool point error
  sigmas: 3                        # the bound covers this many sigmas
tool:                              # gripper holding a card, in DH frame 6 (z along the flange axis)
  tcp_mm: [0, 0, 120]              # tool point: the finger tips
  shapes:
    - {name: palm, shape: box, size_mm: [40, 90, 70], xyz_mm: [0, 0, 55]}
    - {name: finger_left, shape: box, size_mm: [8, 60, 30], xyz_mm: [-6, 0, 105]}
    - {name: finger_right, shape: box, size_mm: [8, 60, 30], xyz_mm: [6, 0, 105]}
    - {name: card, shape: box, size_mm: [2, 80, 100], xyz_mm: [0, 0, 160]}
obstacles:
  - {name: deck, shape: box, size_mm: [3200, 3400, 50], xyz_mm: [0, 0, -25]}
  - {name: ceiling_panel, shape: box, size_mm: [3200, 3400, 50], xyz_mm: [0, 0, 2225]}
  - {name: wall_left, shape: box, size_mm: [50, 3400, 2200], xyz_mm: [-1625, 0, 1100]}
  - {name: wall_right, shape: box, size_mm: [50, 3400, 2200], xyz_mm: [1625, 0, 1100]}
  - {name: wall_aft, shape: box, size_mm: [3200, 50, 2200], xyz_mm: [0, -1225, 1100]}
  - {name: wall_rack, shape: box, size_mm: [3200, 50, 2200], xyz_mm: [0, 1500, 1100]}
  - {name: handrail, shape: cylinder, radius_mm: 16, length_mm: 1800, xyz_mm: [-1550, 0, 1000],
     rpy_deg: [90, 0, 0]}
  - {name: stowage_box, shape: box, size_mm: [350, 300, 300], xyz_mm: [1100, -700, 150]}
rack:                              # expanded into boxes named rack_*
  front_mm: [0, 1300, 800]              # centre of the front face; slots open towards -y (the arm)
  slots: 8
  pitch_mm: 20
  card_mm: [2, 100, 80]            # thickness, depth (insertion), height
  clearance_mm: 1                  # free play on each side of a card
  depth_mm: 120
  height_mm: 110
  wall_mm: 10
tasks:                             # insert/extract every slot (see safelearn/tasks.py)
  depth_mm: 85                     # card front edge this deep in the slot when inserted
  margin_mm: 2                     # clearance a task keeps from everything but its slot
  lateral_tol_mm: 0.5              # the default tolerances share the 1 mm play of the slot:
  angular_tol_deg: 0.318           # 0.5 mm + 0.318 deg x 90 mm (card front lever) = 1 mm
  card_side: 1
risk_zones:
  - {name: rack, obstacles: ["rack_*"], margin_mm: 40}
