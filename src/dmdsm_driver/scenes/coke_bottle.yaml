# Coke bottle (paper Fig. 7/8, Table II): 0.35 mm PET bottle, r = 32 mm, coke up to 110 mm.
# Three vertical line scans ("triple scan") at turntable angles 0, 120 and 240 deg, 10 mm
# stand-off; the stage beam is the same for all three (one mount): v_B = Rz(theta)^T [-1,0,0].
name: coke_bottle
description: coke bottle, triple line scan across the liquid level
frame_id: base
sound_speed: 343.0
seed: 31
classes: ['pet|air', 'pet|coke']
objects:
  - name: bottle
    shape: cylinder
    center: [0.0, 0.0, 0.0]
    axis: [0.0, 0.0, 1.0]
    radius: 0.032
    height: 0.20
    wall: {material: pet, thickness: 0.00035}
    fill: {material: coke, level: 0.11}
scans:
  - type: line
    angle_deg: 0.0
    start: [0.042, 0.0, 0.06]
    end: [0.042, 0.0, 0.16]
    beam: [-1.0, 0.0, 0.0]
    points: 15
  - type: line
    angle_deg: 120.0
    start: [-0.021, -0.036373067, 0.065]
    end: [-0.021, -0.036373067, 0.155]
    beam: [0.5, 0.8660254038, 0.0]
    points: 14
  - type: line
    angle_deg: 240.0
    start: [-0.021, 0.036373067, 0.07]
    end: [-0.021, 0.036373067, 0.15]
    beam: [0.5, -0.8660254038, 0.0]
    points: 14
