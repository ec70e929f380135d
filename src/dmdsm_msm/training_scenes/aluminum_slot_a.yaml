# Training scene for the aluminum_slot label set (one class): wider slot, other stand-off.
name: aluminum_slot_a
description: training - aluminium slot block, other slot width and height
frame_id: base
sound_speed: 343.0
seed: 1011
objects:
  - name: slot_block
    shape: extrusion
    center: [0.0, 0.0, 0.0]
    profile: [[-0.020, 0.030], [-0.006, 0.030], [-0.006, 0.027], [0.006, 0.027],
              [0.006, 0.030], [0.020, 0.030]]
    length: 0.030
    depth: 0.020
    material: aluminum
scans:
  - type: line
    start: [-0.018, 0.0, 0.0385]
    end: [0.018, 0.0, 0.0385]
    beam: [0.0, 0.0, -1.0]
    points: 60
