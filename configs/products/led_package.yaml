# LED package, 50 x 100 x 50 mm: five in a row across their width, with a wide margin.
name: led_package
size:
  width_mm: 50        # across the row of slots (robot X)
  length_mm: 100      # the long axis; the suction point varies along it (robot Y)
  height_mm: 50
mass_kg: 0.15
label:
  background_rgb: [236, 232, 220]
  ink_rgb: [30, 60, 150]
  accent_rgb: [200, 50, 40]
  pattern_seed: 11
box:
  slots: 5
  clearance_mm: 10     # per slot, split on both sides: +-5 mm of play (the wide margin)
  wall_height_mm: 40
  wall_thickness_mm: 5
  floor_thickness_mm: 4
  slot0_xy_m: [-0.12, 0.30]   # centre of the pre-placed product's slot, robot base frame
  table_z_m: 0.0
suction_offset_range_mm: 10    # the pads land up to +-10 mm off centre along the long axis
supply:                        # where the next product waits (the sequential task's pick pose)
  xy_m: [0.25, 0.17]
  surface_z_m: 0.0
motion:
  servo_clearance_mm: 15       # held product above the rim and the placed neighbours
  release_gap_mm: 1
  approach_mm: 30
  pick_gap_mm: 0.5            # pads stop this far above the product top; the cups seal across it
# Crop regions per camera, keyed by serial and colour mode: [x, y, w, h] in pixels of the full
# image. Hand (from 'ihvs calibrate crop --auto'): a window on the previously placed product,
# clear of the wall or older neighbour beyond it and of the held product at every start within
# +-10 mm of the goal, so every stage looks alike. In-hand: the held product's face.
crops:
  hand:
    SIM-HAND-01@424x240: [196, 72, 64, 96]
  inhand:
    SIM-INHAND-01@424x240: [40, 15, 344, 172]
