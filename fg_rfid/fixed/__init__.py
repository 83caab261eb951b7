"""Fixed-antenna tracking of a moving tag.

- ``inputs``: a fixed-mode recording opened and validated once, with its tag, its installation
  and the hyperbola network (what every tracker starts from);
- ``pairs``: time alignment of the antennas, phase differences per antenna pair, 2 pi jump
  correction and candidate sequences (the published pipeline's front end, [P2]);
- ``nn_kf``: the published pipeline, hyperbola network + rejection + Kalman filter;
- ``factor_graph``: the project's tracker on every read's phase (a package of collaborators);
- ``streaming``: a recording replayed through the streaming tracker (``fg-rfid track --live``);
- ``all_tags``: every tag at once, one tracker per tag on this process, a process pool or Ray
  (``fg-rfid track --all-tags``, the streaming ``Fleet``);
- ``track``: ``track(path, method='fg'|'nn-kf', ...)``, what ``fg-rfid track`` calls
  (``from fg_rfid.fixed.track import track``).
"""
