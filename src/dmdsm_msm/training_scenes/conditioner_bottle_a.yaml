# Training scene for the conditioner_bottle label set: fill 90 mm, scan at 8.5/11.5 mm.
name: conditioner_bottle_a
description: training - conditioner bottle, fill 90 mm
frame_id: base
sound_speed: 343.0
seed: 1061
classes: ['hdpe|lotion', 'hdpe|air', 'pp']
objects:
  - name: body
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    radius: 0.025
    height: 0.150
    wall: {material: hdpe, thickness: 0.0008}
    fill: {material: lotion, level: 0.090}
  - name: cap
    shape: cylinder
    center: [0.0, 0.0, 0.150]
    radius: 0.022
    height: 0.030
    material: pp
scans:
  - type: line
    start: [0.0335, 0.0, 0.010]
    end: [0.0335, 0.0, 0.178]
    beam: [-1.0, 0.0, 0.0]
    points: 120
