"""Camera model and geolocation.

* :mod:`~payload_app.geo.frames`: rotations (scalar-first quaternions, aerospace Euler), the
  optical -> FRD axis swap, local NED <-> geodetic with explicit AMSL/ellipsoid handling;
* :mod:`~payload_app.geo.camera`: pinhole + OpenCV distortion camera on a mount or gimbal,
  projection of NED points and back-projection of pixels (the synthetic world renders with it);
* :mod:`~payload_app.geo.terrain`: ground-height sources (grid file, TERRAIN_REPORT) and ray/terrain
  intersection;
* :mod:`~payload_app.geo.uncertainty`: first-order horizontal covariance from pixel, attitude,
  altitude and timing errors;
* :mod:`~payload_app.geo.footprint`: the camera's ground footprint (for the tracker);
* :mod:`~payload_app.geo.geolocate`: :class:`~payload_app.geo.geolocate.Geolocator`, detections ->
  :class:`~payload_app.types.GeoTarget` or :class:`~payload_app.geo.geolocate.GeoRejected`;
* :mod:`~payload_app.geo.cli`: ``payload-app geo locate``.
"""
