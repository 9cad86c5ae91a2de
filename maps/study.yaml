image: study.pgm
mode: trinary
resolution: 0.05
origin: [-9.6, -5.8, 0.0]
negate: 0
occupied_thresh: 0.65
free_thresh: 0.196
