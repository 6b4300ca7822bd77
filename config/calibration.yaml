# fishrig calibration (paper section 2.3); written by tools/calibrate
a: 0.0015625
b: 0.0
c: 0.001851851851851852
d: 0.0
e: 1366.0
f: 0.0
g: 768.0
h: 0.0
camera_size:
- 640
- 540
display_size:
- 1366
- 768
notes: {}
