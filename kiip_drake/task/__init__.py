"""Pick, observe, classify: clearing a cluttered pile (the paper's Section 4.2) as one Drake
Diagram (``task.diagram``): a station, the KIIP systems, a classifier and the TaskPlanner
(``task.planner``, its decisions in ``task.decisions`` and ``task.handlers``), run by one
Simulator (``task.episode.run_episode``); the report joins what the robot did with the
simulator's ground truth (``task.report``, ``task.observer``)."""
