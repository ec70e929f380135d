# Training scene for the wire_cutter label set: scanned along y across the handle side
# at another height, other seed.
name: wire_cutter_b
description: training - wire cutter scanned at another height
frame_id: base
sound_speed: 343.0
seed: 1052
classes: ['steel', 'rubber']
objects:
  - {name: jaws, shape: box, center: [-0.030, 0.0, 0.006], size: [0.030, 0.014, 0.012], material: steel}
  - {name: handle, shape: box, center: [0.0225, 0.0, 0.0075], size: [0.075, 0.020, 0.015], material: rubber}
scans:
  - type: line
    start: [-0.043, 0.002, 0.0225]
    end: [0.058, 0.002, 0.0225]
    beam: [0.0, 0.0, -1.0]
    points: 100
