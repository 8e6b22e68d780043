"""The bus: every message type (:mod:`~runtime.bus.messages`), every key expression
(:mod:`~runtime.bus.keys`), the Zenoh session configuration (:mod:`~runtime.bus.zenoh_config`),
the node base (:mod:`~runtime.bus.node`), the node runner (:mod:`~runtime.bus.node_main`) and
the one-owner folder lock (:mod:`~runtime.bus.folder_lock`).

May import :mod:`runtime.planning` (the ``Trajectory`` of a ``TrajectoryMsg``) and
:mod:`runtime.control` (the node's fixed-rate loop); never recording, nodes, launch or CLI.
"""
