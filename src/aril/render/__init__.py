"""Videos and picture strips of monitored rollouts (``aril render``).

:func:`render_rollouts` runs a bundle's policy under :class:`aril.gate.monitor.Monitor` on test
instances, renders every state off-screen (MuJoCo through EGL) and writes one video, MP4 or
GIF. Under each camera frame runs the uncertainty trace so far, with the threshold line; at
an alarm a red marker and a vertical line mark the takeover, and the scripted expert
(:func:`aril.tasks.make_expert`) finishes the episode, as it would in active learning
(with its full step budget counted from the takeover, as :func:`aril.data.demos.demonstrate`
gives it). A caption band on top of each frame says who acts (``policy``, ``ALARM``,
``expert``); the last frame of an episode says how it ended. After an alarm the episode is
also run on from a snapshot of the alarm state with the policy alone, without the expert
and without drawing it, so that the video can say whether the alarm caught a failure.

:func:`failure_strip` (:func:`write_failure_strip` for a PNG) draws a few frames of a
*caught failure*: a test episode which the policy, run alone to the end (alarms do not stop
it, as in :func:`aril.loop.evaluate.evaluate_policy`), does not solve, and in which the monitor
alarmed. That is a true positive of the paper's failure prediction (section 4.2): the
failure the monitor would have handed over before.

Gate. Both take a :class:`aril.settings.Gate` (default: the task's,
:meth:`aril.tasks.Task.default_gate`, the paper's 5-step DAE gate) and, for a calibrated
rule, a :class:`aril.gate.uncertainty.Calibration`; or a ready :class:`~aril.gate.monitor.Monitor`
of the bundle (:meth:`Monitor.from_parts`), e.g. one whose missing baseline network
``aril render`` trained first. :func:`make_monitor` alone turns these into the monitor.

Cost. The trace panel is drawn with matplotlib (Agg) twice per episode, without and with the
whole trace, on one reused figure; each frame then reveals the full version up to the
current step's pixel column (a numpy slice copy), and the alarm marker and a cursor are
painted with numpy. Caption text is drawn with Pillow on the band alone. Camera rendering
dominates the cost of a frame (see the ``seconds`` of the summary).

Modules: :mod:`~aril.render.rollouts` (the render env, the monitor, running episodes, the
caught-failure search), :mod:`~aril.render.frames` (captions, compositing),
:mod:`~aril.render.panel` (the trace panel), :mod:`~aril.render.video` (atomic MP4, GIF and
PNG files), :mod:`~aril.render.rollout_video` (:func:`render_rollouts`) and
:mod:`~aril.render.strip` (the failure strip).
"""

from __future__ import annotations

from aril.render.rollout_video import ALARM_HOLD_S, END_HOLD_S, FPS, render_rollouts
from aril.render.rollouts import CAMERA, CaughtFailure, find_caught_failure, make_monitor
from aril.render.strip import failure_strip, write_failure_strip
from aril.render.video import VIDEO_FORMATS, check_writable, png_bytes, video_format

__all__ = [
    "ALARM_HOLD_S",
    "CAMERA",
    "END_HOLD_S",
    "FPS",
    "VIDEO_FORMATS",
    "CaughtFailure",
    "check_writable",
    "failure_strip",
    "find_caught_failure",
    "make_monitor",
    "png_bytes",
    "render_rollouts",
    "video_format",
    "write_failure_strip",
]
