"""Fixed-antenna tracking of a moving tag.

- ``pairs``: time alignment of the antennas, phase differences per antenna pair, 2 pi jump
  correction and candidate sequences (the published pipeline's front end);
- ``nn_kf``: the published pipeline, hyperbola network + rejection + Kalman filter;
- ``factor_graph``: the project's tracker on every read's phase;
- ``track``: ``track(path, method='fg'|'nn-kf', ...)``, what ``fg-rfid track`` calls
  (``from fg_rfid.fixed.track import track``).
"""
