# Training scene for the conditioner_bottle label set: fill 50 mm, scanned from +y.
name: conditioner_bottle_b
description: training - conditioner bottle, fill 50 mm, scanned from +y
frame_id: base
sound_speed: 343.0
seed: 1062
classes: ['hdpe|lotion', 'hdpe|air', 'pp']
objects:
  - name: body
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    radius: 0.025
    height: 0.150
    wall: {material: hdpe, thickness: 0.0008}
    fill: {material: lotion, level: 0.050}
  - name: cap
    shape: cylinder
    center: [0.0, 0.0, 0.150]
    radius: 0.022
    height: 0.030
    material: pp
scans:
  - type: line
    start: [0.0, 0.0345, 0.015]
    end: [0.0, 0.0345, 0.178]
    beam: [0.0, -1.0, 0.0]
    points: 120
