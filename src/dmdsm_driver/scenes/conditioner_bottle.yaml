# Conditioner bottle (paper Fig. 9g/h, Table II): a white HDPE bottle (0.8 mm wall, r = 25 mm)
# part-filled with lotion (70 mm) and a polypropylene cap (r = 22 mm) on top.  One vertical
# line scan, beam -x: stand-off 9 mm on the body, 12 mm on the cap.
name: conditioner_bottle
description: HDPE conditioner bottle with lotion and a PP cap, single line scan
frame_id: base
sound_speed: 343.0
seed: 61
objects:
  - name: body
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    radius: 0.025
    height: 0.150
    wall: {material: hdpe, thickness: 0.0008}
    fill: {material: lotion, level: 0.070}
  - name: cap
    shape: cylinder
    center: [0.0, 0.0, 0.150]
    radius: 0.022
    height: 0.030
    material: pp
scans:
  - type: line
    start: [0.034, 0.0, 0.020]
    end: [0.034, 0.0, 0.175]
    beam: [-1.0, 0.0, 0.0]
    points: 30
