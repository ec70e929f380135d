# Half-wrapped eraser (paper Fig. 9e/f, Table II): a vinyl eraser (60 x 20 x 10 mm) pushed
# halfway out of its paper sleeve (0.2 mm).  Along y: the empty end of the sleeve
# (paper|air), the sleeve over the eraser (paper|vinyl), the bare eraser (vinyl).  Scanned
# from above along y (beam -z) at 9.6-10 mm stand-off.
name: eraser
description: eraser half out of its paper sleeve, single line scan
frame_id: base
sound_speed: 343.0
seed: 71
classes: ['paper|vinyl', 'vinyl', 'paper|air']
objects:
  - name: sleeve_empty
    shape: box
    center: [0.0, -0.020, 0.0052]
    size: [0.0204, 0.020, 0.0104]
    wall: {material: paper, thickness: 0.0002}
  - name: sleeve_on_eraser
    shape: box
    center: [0.0, 0.0, 0.0052]
    size: [0.0204, 0.020, 0.0104]
    wall: {material: paper, thickness: 0.0002}
    fill: {material: vinyl, level: 0.0104}
  - name: eraser_bare
    shape: box
    center: [0.0, 0.030, 0.005]
    size: [0.020, 0.040, 0.010]
    material: vinyl
scans:
  - type: line
    start: [0.0, -0.028, 0.020]
    end: [0.0, 0.048, 0.020]
    beam: [0.0, 0.0, -1.0]
    points: 49
