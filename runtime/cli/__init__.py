"""The ``lfd`` command (:mod:`~runtime.cli.main`) and the subcommands that ``runtime`` provides:
``planners``, ``launch``, ``router``, ``inspect``, ``learn`` (each module has ``add_arguments``
and ``run``; ``sim`` adds ``eval`` and ``record`` through the same entry-point group).

The top layer: may import any other subpackage of ``runtime``; nothing imports it but
``module_main`` users.
"""
