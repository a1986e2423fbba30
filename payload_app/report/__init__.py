"""Reports and the flight record.

* ``sink.ReportSink``: tracks and frame sets -> budgeted MAVLink reports (``encoders``,
  ``budget``, ``primary``); ``adsb_mirror.AdsbMirror``: the opt-in GCS-only ADSB_VEHICLE mirror.
* ``store.SessionStore``: one session directory per flight (SQLite WAL written by one thread,
  ``manifest.json``); ``export``: GeoJSON, CSV, KML.
* ``gcs.GroundTool``: the ground tool (``received`` decodes reports, ``track_map`` draws them).
* ``cli``: ``payload-app export`` and ``payload-app gcs``.
"""
