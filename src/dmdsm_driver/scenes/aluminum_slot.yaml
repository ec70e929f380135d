# Aluminium slot (paper §V-A, Fig. 6, Table I): an extruded aluminium block with a 9.6 mm wide,
# 4 mm deep slot, scanned from above across the slot (beam -z).  Stand-off 8 mm on the top
# faces and 12 mm in the slot.  The scan points at x = +-5 mm sit 0.2 mm from the slot edges,
# so their beam footprint straddles the edge (mixed echoes).
name: aluminum_slot
description: aluminium slot for the contour-reconstruction test (Table I)
frame_id: base
sound_speed: 343.0
seed: 11
objects:
  - name: slot_block
    shape: extrusion
    center: [0.0, 0.0, 0.0]
    profile: [[-0.020, 0.030], [-0.0048, 0.030], [-0.0048, 0.026], [0.0048, 0.026],
              [0.0048, 0.030], [0.020, 0.030]]
    length: 0.030
    depth: 0.020
    material: aluminum
scans:
  - type: line
    start: [-0.018, 0.0, 0.038]
    end: [0.018, 0.0, 0.038]
    beam: [0.0, 0.0, -1.0]
    points: 37
