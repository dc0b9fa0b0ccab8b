"""robosuite 1.5.2's Panda (Lift, Stack, PickPlaceCan) as an aril task family.

Self-contained: :mod:`.specs` (the three tasks, their flat state and step budgets),
:mod:`.instances` (instances and snapshots, plain data), :mod:`.env`
(:class:`~.env.RobosuiteEnv`: lean step, exact snapshots), :mod:`.experts` (state-feedback
phase machines), :mod:`.task` (:class:`~.task.RobosuiteTask`), :mod:`.tasks` (the three tasks
and their preset sizes) and :mod:`.overhead` (the lean step's cost against MuJoCo's).
robosuite is imported only when an env is built. Registering these tasks is done elsewhere.
"""
