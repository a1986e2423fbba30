"""Synthetic tri-modal world: roads, vehicles, clutter, and the RGB/thermal/event renderer.

World model (local NED metres of the scenario origin, sim time ``t_s``):

* :mod:`~sitl.world.settings` - ``WorldSettings``, the ``[world]`` section of a scenario;
* :mod:`~sitl.world.terrain` - flat / sloped / height-grid ground (``relief_m`` peak to peak) and ray hits;
* :mod:`~sitl.world.dem` - the terrain exported as a DEM GeoTIFF (what the payload is given);
* :mod:`~sitl.world.roads` - street graph (grid, arterials, curved streets);
* :mod:`~sitl.world.vehicles` - vehicle kinds, sizes, paints and parts;
* :mod:`~sitl.world.traffic` - routes, speed profiles, stop lines and queues, parking spots;
* :mod:`~sitl.world.clutter` - buildings, roof units, trees, parking lots, hot bait objects;
* :mod:`~sitl.world.world` - ``World``: ``vehicles_at(t_s)``, ``truth_at(t_s)``.

Rendering (through :class:`payload_app.geo.camera.CameraModel`, the payload's own model):

* :mod:`~sitl.world.appearance` - illumination per time of day, apparent temperatures;
* :mod:`~sitl.world.ortho` - precomputed ground rasters; :mod:`~sitl.world.scene` - 3-D solids;
* :mod:`~sitl.world.rasterize` - one render pass; :mod:`~sitl.world.event_sim` - event camera;
* :mod:`~sitl.world.renderer` - ``Renderer.render(pose_at, t_s, time_of_day, rng)``;
* :mod:`~sitl.world.true_camera` - the TRUE camera and exposure latency (the scenario's ``[errors]``);
* :mod:`~sitl.world.truth` - visible boxes, occlusion, truncation; vehicles near the footprint.

Outputs: :mod:`~sitl.world.dataset` (paper-layout writer), :mod:`~sitl.world.preview`,
:mod:`~sitl.world.cli` (``payload-app dataset synth|preview``), :mod:`~sitl.world.live`
(synthetic cameras for SITL), :mod:`~sitl.world.bench`.
"""
