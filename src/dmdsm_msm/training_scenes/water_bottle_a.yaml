# Training scene for the water_bottle label set (NOT the fixture): other fill level,
# stand-off 11.5 mm, longer scan, other seed.
name: water_bottle_a
description: training - PET water bottle, fill 100 mm, line scan at 11.5 mm
frame_id: base
sound_speed: 343.0
seed: 1021
classes: ['pet|air', 'pet|water']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.033
    height: 0.20
    wall: {material: pet, thickness: 0.0003}
    fill: {material: water, level: 0.10}
scans:
  - type: line
    start: [0.0445, 0.0, 0.03]
    end: [0.0445, 0.0, 0.19]
    beam: [-1.0, 0.0, 0.0]
    points: 100
