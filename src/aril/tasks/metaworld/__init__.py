"""Meta-World's Sawyer tasks (v3) as an aril task family: the env, the experts, the specs.

Self-contained: :mod:`.specs` (the six tasks and their step budgets), :mod:`.env`
(:class:`~.env.MetaWorldEnv`, instances and exact snapshots), :mod:`.experts` (Meta-World's
scripted policies) and :mod:`.overhead` (the lean step's cost against MuJoCo's). Nothing here
imports the rest of aril; registering these tasks is done elsewhere.
"""
