# Training scene for the coke_bottle label set: fill 100 mm, one line at 10.5 mm.
name: coke_bottle_a
description: training - coke bottle, fill 100 mm, line scan at 10.5 mm
frame_id: base
sound_speed: 343.0
seed: 1031
classes: ['pet|air', 'pet|coke']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.032
    height: 0.20
    wall: {material: pet, thickness: 0.00035}
    fill: {material: coke, level: 0.10}
scans:
  - type: line
    start: [0.0425, 0.0, 0.04]
    end: [0.0425, 0.0, 0.18]
    beam: [-1.0, 0.0, 0.0]
    points: 100
