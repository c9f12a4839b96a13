"""The mission runner behind ``coman-valve scenario`` / ``coman-valve demo`` / ``coman-valve montecarlo``.

It plays the paper's experiment end to end like a pilot would, only through the nodes' public topics,
services and actions: reset the world, wait for perception to confirm the valve, walk to a stance
(ApproachValve), then repeat Reach - Grasp - Rotate - Release - Disengage (paper Fig. 6) until the valve has
turned by the target angle. Everything is recorded to ``bags/<run-name>/`` and plotted there, and a summary is
printed and written as JSON.

The robot's nodes run either composed in this process (default) or as separate processes (``--processes``),
the way users start them with ``ros2 run``. Ground truth (``/coman/sim/ground_truth/*``) is read only to
*report* how far the valve really turned; nothing drives the mission from it.

Modules: :mod:`.config` (what a mission is asked and reports), :mod:`.launcher` (the nodes, their parameters,
the DDS domain), :mod:`.observer` (ground truth for the report), :mod:`.mission` (the phases),
:mod:`.runner` (one mission end to end), :mod:`.montecarlo`, :mod:`.cli` (the command line).
"""
