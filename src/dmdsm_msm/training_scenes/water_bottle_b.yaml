# Training scene for the water_bottle label set: scanned from the -y side at 8.5 mm,
# fill 70 mm, other seed.
name: water_bottle_b
description: training - PET water bottle, fill 70 mm, line scan from -y at 8.5 mm
frame_id: base
sound_speed: 343.0
seed: 1022
classes: ['pet|air', 'pet|water']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.033
    height: 0.20
    wall: {material: pet, thickness: 0.0003}
    fill: {material: water, level: 0.07}
scans:
  - type: line
    start: [0.0, -0.0415, 0.01]
    end: [0.0, -0.0415, 0.17]
    beam: [0.0, 1.0, 0.0]
    points: 100
