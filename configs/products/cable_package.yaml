# Cable package, 80 x 210 x 50 mm: five in a row across their width, with a tight margin that
# needs the more accurate positioning.
name: cable_package
size:
  width_mm: 80
  length_mm: 210
  height_mm: 50
mass_kg: 0.30
label:
  background_rgb: [225, 228, 236]
  ink_rgb: [20, 20, 24]
  accent_rgb: [230, 150, 20]
  pattern_seed: 23
box:
  slots: 5
  clearance_mm: 4      # per slot, split on both sides: +-2 mm of play (the tight margin)
  wall_height_mm: 40
  wall_thickness_mm: 5
  floor_thickness_mm: 4
  slot0_xy_m: [-0.168, 0.30]
  table_z_m: 0.0
suction_offset_range_mm: 10
supply:
  xy_m: [0.28, 0.13]
  surface_z_m: 0.0
motion:
  servo_clearance_mm: 15
  release_gap_mm: 1
  approach_mm: 30
  pick_gap_mm: 0.5            # pads stop this far above the product top; the cups seal across it
# Crop regions per camera, keyed by serial and colour mode: [x, y, w, h] in pixels of the full
# image. Hand (from 'ihvs calibrate crop --auto'): a window on the previously placed product,
# clear of the wall or older neighbour beyond it and of the held product at every start within
# +-10 mm of the goal, so every stage looks alike. In-hand: the held product's face.
crops:
  hand:
    SIM-HAND-01@424x240: [144, 72, 100, 96]
  inhand:
    SIM-INHAND-01@424x240: [20, 30, 384, 192]
