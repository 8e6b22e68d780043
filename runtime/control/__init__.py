"""The real-time control core, without any bus: the fixed-rate loop (:mod:`~runtime.control.loop`)
and the Ruckig interpolation core (:mod:`~runtime.control.interpolation`).

Imports nothing else of ``runtime`` (the lowest layer, beside :mod:`runtime.planning`).
"""
