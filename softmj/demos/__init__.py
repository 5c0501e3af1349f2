"""The co-simulation demos, shipped so an install can run and time them.

`push_2d` (a planar finger dents a dough block) and `grasp_lift_3d` (a gripper lifts a dough
cube): each has `build` (the CoSimulation), `scenario` (its phases) and `run` (the whole demo
with its measurements). examples/push_2d.py and examples/grasp_lift_3d.py are their command
lines; `softmj bench cosim` times them.
"""
