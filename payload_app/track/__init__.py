"""Ground-plane multi-target tracking and its evaluation.

* :mod:`~payload_app.track.kalman`: constant-velocity Kalman filters (filterpy process noise),
  vectorised over tracks;
* :mod:`~payload_app.track.association`: Mahalanobis gating and Hungarian assignment;
* :mod:`~payload_app.track.lifecycle`: a track's states (tentative, confirmed, coasting, lost);
* :mod:`~payload_app.track.tracker`: :class:`~payload_app.track.tracker.Tracker`, called once per
  frame set with the frame's :class:`~payload_app.types.GeoTarget` s;
* :mod:`~payload_app.track.evaluate`: CEP50/R95, precision, h_acc honesty, recall and purity of a SITL
  run, from its files (:mod:`~payload_app.track.run_files`) against truth at each frame time
  (:mod:`~payload_app.track.truth_index`), with MOTA/IDF1/HOTA (:mod:`~payload_app.track.mot`, TrackEval);
* :mod:`~payload_app.track.bench`: ``payload-app bench track``;
* :mod:`~payload_app.track.cli`: ``payload-app eval-track``.
"""
