"""``aril serve``: the robot on a web page, gated by its uncertainty, with a person to take over.

The robot runs its policy under the runtime monitor at the control rate; an alarm stops it
and the page asks the person to take over with the keyboard (or the person takes over at any
moment). Every human segment becomes a demonstration, saved at once into the session's
dataset, and every ``mu`` of them retrain the networks in the background.

Modules: :mod:`~aril.serve.session` (the state machine and the control loop),
:mod:`~aril.serve.teleop` (the page's keys or the scripted expert),
:mod:`~aril.serve.store` (the session directory), :mod:`~aril.serve.app` (the web app and
its websocket protocol), :mod:`~aril.serve.server` (start-up) and :mod:`~aril.serve.core`
(the only module that calls aril's training, bundle and uncertainty code).
"""
