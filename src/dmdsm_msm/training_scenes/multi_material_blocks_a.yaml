# Training scene for the multi_material_blocks label set: blocks in another order,
# scan at another stand-off/height, other seed (not the fixture).
name: multi_material_blocks_a
description: training - eight material blocks, permuted order
frame_id: base
sound_speed: 343.0
seed: 1041
classes: ['aluminum', 'brass', 'copper', 'steel', 'wood', 'rubber', 'abs', 'pmma']
objects:
  - {name: b_pmma, shape: box, center: [0.0005, -0.035, 0.010], size: [0.020, 0.010, 0.020], material: pmma}
  - {name: b_steel, shape: box, center: [-0.0010, -0.025, 0.010], size: [0.020, 0.010, 0.020], material: steel}
  - {name: b_wood, shape: box, center: [0.0010, -0.015, 0.010], size: [0.020, 0.010, 0.020], material: wood}
  - {name: b_aluminum, shape: box, center: [0.0000, -0.005, 0.010], size: [0.020, 0.010, 0.020], material: aluminum}
  - {name: b_abs, shape: box, center: [-0.0005, 0.005, 0.010], size: [0.020, 0.010, 0.020], material: abs}
  - {name: b_copper, shape: box, center: [0.0015, 0.015, 0.010], size: [0.020, 0.010, 0.020], material: copper}
  - {name: b_rubber, shape: box, center: [0.0000, 0.025, 0.010], size: [0.020, 0.010, 0.020], material: rubber}
  - {name: b_brass, shape: box, center: [-0.0010, 0.035, 0.010], size: [0.020, 0.010, 0.020], material: brass}
scans:
  - type: line
    start: [0.0205, -0.0395, 0.012]
    end: [0.0205, 0.0395, 0.012]
    beam: [-1.0, 0.0, 0.0]
    points: 160
