# Training scene for the wire_cutter label set: longer jaws, shorter handle, 11 mm.
name: wire_cutter_a
description: training - wire cutter, other proportions, line scan
frame_id: base
sound_speed: 343.0
seed: 1051
classes: ['steel', 'rubber']
objects:
  - {name: jaws, shape: box, center: [-0.025, 0.0, 0.006], size: [0.040, 0.014, 0.012], material: steel}
  - {name: handle, shape: box, center: [0.0275, 0.0, 0.0075], size: [0.065, 0.020, 0.015], material: rubber}
scans:
  - type: line
    start: [-0.044, 0.0, 0.0245]
    end: [0.058, 0.0, 0.0245]
    beam: [0.0, 0.0, -1.0]
    points: 100
