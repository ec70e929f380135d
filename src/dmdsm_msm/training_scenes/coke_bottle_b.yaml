# Training scene for the coke_bottle label set: fill 120 mm, line at 60 deg, 9.5 mm.
name: coke_bottle_b
description: training - coke bottle, fill 120 mm, line scan at 60 deg and 9.5 mm
frame_id: base
sound_speed: 343.0
seed: 1032
classes: ['pet|air', 'pet|coke']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.032
    height: 0.20
    wall: {material: pet, thickness: 0.00035}
    fill: {material: coke, level: 0.12}
scans:
  - type: line
    start: [0.02075, 0.0359401, 0.05]
    end: [0.02075, 0.0359401, 0.19]
    beam: [-0.5, -0.8660254038, 0.0]
    points: 100
