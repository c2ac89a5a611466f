"""How right the labels of a finished ``s2i run`` are, against the simulator's truth (the policy
grid's annotations)."""
