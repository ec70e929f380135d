# Multi-material blocks (paper Fig. 9a/b, Table II): eight 10 mm wide blocks of different
# materials side by side along y, front faces at slightly different depths (stand-off
# 8.5-11.5 mm), one horizontal line scan along y (beam -x).  Points near a block joint see
# both materials in the beam footprint.
name: multi_material_blocks
description: eight blocks of different materials, single line scan
frame_id: base
sound_speed: 343.0
seed: 41
objects:
  - {name: b_aluminum, shape: box, center: [0.0, -0.035, 0.010], size: [0.020, 0.010, 0.020], material: aluminum}
  - {name: b_brass,    shape: box, center: [0.0010, -0.025, 0.010], size: [0.020, 0.010, 0.020], material: brass}
  - {name: b_copper,   shape: box, center: [-0.0005, -0.015, 0.010], size: [0.020, 0.010, 0.020], material: copper}
  - {name: b_steel,    shape: box, center: [0.0015, -0.005, 0.010], size: [0.020, 0.010, 0.020], material: steel}
  - {name: b_wood,     shape: box, center: [-0.0010, 0.005, 0.010], size: [0.020, 0.010, 0.020], material: wood}
  - {name: b_rubber,   shape: box, center: [0.0005, 0.015, 0.010], size: [0.020, 0.010, 0.020], material: rubber}
  - {name: b_abs,      shape: box, center: [-0.0015, 0.025, 0.010], size: [0.020, 0.010, 0.020], material: abs}
  - {name: b_pmma,     shape: box, center: [0.0, 0.035, 0.010], size: [0.020, 0.010, 0.020], material: pmma}
scans:
  - type: line
    start: [0.020, -0.0395, 0.010]
    end: [0.020, 0.0395, 0.010]
    beam: [-1.0, 0.0, 0.0]
    points: 98
