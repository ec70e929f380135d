# Half-filled water bottle (paper Fig. 1, Table II): a 0.3 mm PET bottle, r = 33 mm, filled
# with water to 90 mm, one vertical line scan at 10 mm stand-off across the water line.
name: water_bottle
description: half-filled PET water bottle, single line scan
frame_id: base
sound_speed: 343.0
seed: 21
classes: ['pet|air', 'pet|water']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.033
    height: 0.20
    wall: {material: pet, thickness: 0.0003}
    fill: {material: water, level: 0.09}
scans:
  - type: line
    start: [0.043, 0.0, 0.02]
    end: [0.043, 0.0, 0.18]
    beam: [-1.0, 0.0, 0.0]
    points: 20
