# Wire cutter (paper Fig. 9c/d, Table II) lying flat on the table, scanned from above along
# its length (beam -z): steel jaws/head (top 12 mm) and a rubber-sleeved handle (top 15 mm).
name: wire_cutter
description: wire cutter, steel head and rubber handle, single line scan
frame_id: base
sound_speed: 343.0
seed: 51
objects:
  - {name: jaws, shape: box, center: [-0.030, 0.0, 0.006], size: [0.030, 0.014, 0.012], material: steel}
  - {name: handle, shape: box, center: [0.0225, 0.0, 0.0075], size: [0.075, 0.020, 0.015], material: rubber}
scans:
  - type: line
    start: [-0.044, 0.0, 0.0235]
    end: [0.044, 0.0, 0.0235]
    beam: [0.0, 0.0, -1.0]
    points: 45
