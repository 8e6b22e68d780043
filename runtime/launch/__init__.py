"""Launching: the launch-file schema, validated whole before anything starts
(:mod:`~runtime.launch.config`), and the launcher that starts, watches and stops the nodes
(:mod:`~runtime.launch.launcher`).

May import :mod:`runtime.bus` (and what it may); never a node kind or the CLI.
"""
