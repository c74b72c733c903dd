"""Learning from the robot's own scans: the FG, FG-OL and OL-E2E networks, FG pretraining
(ModelNet10 or a procedural corpus), training and evaluation, open-set rejection, safe
checkpoints and the SQLite object library."""
