"""Trials: recording to MCAP, the paper's pass/fail checks, scripted headless trials and replay.

Layer: above ``server.core`` (it watches the Controller and submits commands like any front end), below
``server.api`` and ``server.scene`` (which serve and draw it) and the top level. It imports no web or 3D
library. The design record is ``docs/trials.md``.
"""
