"""The node kinds of ``runtime`` (thin messaging shells around pure cores): ``echo``, ``ticker``,
``interpolator``, ``recorder``, ``planner``. May import every lower layer (planning, control, bus,
recording); never launch or CLI. ``sim`` adds ``slave`` and ``master``.
"""
