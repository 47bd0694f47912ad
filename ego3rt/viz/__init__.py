"""Pictures (headless matplotlib, Agg) and the run report.

- :mod:`ego3rt.viz.bev`: ``render_bev`` map classes in colour, boxes with headings, ground truth
  outlined, ego car and range rings, in the driving view (+x up, +y left).
- :mod:`ego3rt.viz.camera`: ``render_cameras`` every camera with 3D boxes, edges clipped at the near plane.
- :mod:`ego3rt.viz.representation`: ``render_representation`` the eyes' channel mean and PCA colouring,
  on the polar grid and resampled to BEV.
- :mod:`ego3rt.viz.stats`: ``object_locations``, ``location_heatmap``, ``class_counts``, ``render_stats``.
- :mod:`ego3rt.viz.curves`: ``render_training_curves`` (log.jsonl), ``render_pr_curves`` (devkit metric data).
- :mod:`ego3rt.viz.report`: ``write_report(run_dir, metrics, pictures) -> (report.md, report.html)``.
- :mod:`ego3rt.viz.visualize`: ``visualize_checkpoint`` (the ``ego3rt visualize`` command).
"""
