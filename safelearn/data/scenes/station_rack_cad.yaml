# station_rack with its card rack from CAD: the rack's parts are the bodies of a mesh file
# (station_rack_cad.glb, made by scripts/make_rack_mesh.py from station_rack's box rack),
# read as the obstacles rack_back, rack_top, ..., rack_guide_8; everything else as in
# station_rack.yaml. The interior of a station module around a PUMA 560 and its card rack.
# Module frame = the robot's DH frame 0 (base below), z up, shoulder height at z = 0;
# the pedestal stands on the deck at z = -670 mm. Lengths mm, angles deg.
name: station_rack_cad
description: station module with an 8-slot card rack from a CAD mesh
base: {xyz_mm: [0, 0, 0], rpy_deg: [0, 0, 0]}
home_deg:                          # rest pose per robot (others use their robot file's home)
  puma560: [-40, -150, -30, -20, 10, -10]   # folded away from the rack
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
  - {name: deck, shape: box, size_mm: [2600, 2200, 50], xyz_mm: [0, 0, -695]}
  - {name: ceiling_panel, shape: box, size_mm: [2600, 2200, 50], xyz_mm: [0, 0, 1075]}
  - {name: wall_left, shape: box, size_mm: [50, 2200, 1800], xyz_mm: [-1225, 0, 180]}
  - {name: wall_right, shape: box, size_mm: [50, 2200, 1800], xyz_mm: [1225, 0, 180]}
  - {name: wall_aft, shape: box, size_mm: [2600, 50, 1800], xyz_mm: [0, -1025, 180]}
  - {name: wall_rack, shape: box, size_mm: [2600, 50, 1800], xyz_mm: [0, 855, 180]}
  - {name: handrail, shape: cylinder, radius_mm: 16, length_mm: 1400, xyz_mm: [-1150, 0, 250],
     rpy_deg: [90, 0, 0]}
  - {name: stowage_box, shape: box, size_mm: [350, 300, 300], xyz_mm: [850, -550, -520]}
  - {name: rack, shape: mesh, file: station_rack_cad.glb, scale: 1000}   # bodies -> rack_<body>
rack:                              # slots and tasks; its parts are the mesh's bodies
  geometry: obstacles
  front_mm: [-300, 690, -200]            # centre of the front face; slots open towards -y (the arm)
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
