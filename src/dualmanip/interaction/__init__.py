"""The Information Interaction Module: grasp initialisation, feasibility checking and the safety gate.

It bridges the two paths (paper, "Information Interaction Module"):

* :mod:`~dualmanip.interaction.grasp_sampler` turns the object cloud and the grounded region mask into
  grasp candidates whose two contacts lie inside the mask (embedded antipodal sampler; AnyGrasp SDK).
* :mod:`~dualmanip.interaction.feasibility` checks a grasp against correspondence confidence,
  reachability and collision of the 2F-140 (:mod:`~dualmanip.interaction.gripper_model`) with the scene
  cloud during approach and closing, including unintended parts of the target object.
* :mod:`~dualmanip.interaction.gate` is the only way to an :class:`~dualmanip.interaction.gate.ApprovedGrasp`:
  the pick primitive is only ever given a grasp that passed the check, and every request is logged.
"""
