"""Manipulation methods behind one interface (:class:`dualmanip.runtime.method.Method`): DualManip and
the baselines. All share the semantic plan, grasp initialisation, feasibility gate and execution
backend; they differ only in how they adapt to scene change."""
