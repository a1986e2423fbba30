"""Sensor acquisition: cameras, trigger, calibration, 5-channel assembly, recording.

Modules, in data-flow order:

* :mod:`.camera` - the :class:`Camera` protocol, :class:`RawFrame`, :class:`CameraError`.
* :mod:`.opencv_camera` - RGB / thermal (Y16) over OpenCV ``VideoCapture`` (V4L2, files).
* :mod:`.evt3_stream`, :mod:`.events`, :mod:`.event_camera` - EVT 3.0 decoding (``evt3``),
  windowed polarity binning, the event camera.
* :mod:`.replay`, :mod:`.pattern_camera` - recorded-session / dataset replay, generated frames.
* :mod:`.agc` - 16-bit thermal to 8 bits.
* :mod:`.clock`, :mod:`.trigger` - time stamps (local, autopilot, UTC) and the trigger scheduler.
* :mod:`.calibration`, :mod:`.homography_fit` - calibration files and homography estimation.
* :mod:`.assemble` - warps into the common plane and the uint8 (301, 391, 5) FrameSet.
* :mod:`.capture`, :mod:`.source` - capture threads with reconnect, the async FrameSource.
* :mod:`.record` - recording in the dataset layout with a free-space guard.
* :mod:`.build` - building all of it from ``[sensors]`` settings; :mod:`.cli`, :mod:`.bench`.
"""
