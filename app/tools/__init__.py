"""Windows beside the guided workflow, opened from the main window's Tools menu.

* :mod:`app.tools.network_tool` — network calibration of two or more transmitters;
* :mod:`app.tools.planner` — the uncertainty planner: heat maps over a working volume, the
  crew's "expect ± x mm" answer, and the ranking of candidate transmitter placements.

Every number they show is computed in ``core``; long work runs on workers with a progress
bar and Cancel (:mod:`app.widgets.task_panel`).
"""
