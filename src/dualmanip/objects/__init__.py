"""A user's own objects: a mesh in, a simulator object, its tasks and a trained network out.

``dualmanip object add --mesh PATH --name NAME`` prepares the mesh once (:mod:`.prepare`) and keeps it in
the user directory (:mod:`.store`, ``DUALMANIP_HOME`` or ``~/.dualmanip``); :mod:`.mjcf` turns it into the
MJCF the simulator loads; :mod:`dualmanip.sim.tasks.user_objects` makes its tasks.
"""
