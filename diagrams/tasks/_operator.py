"""Wiring shared by the task modules' demonstrators: what a scripted operator sees.

A demonstrator sees the scene only through the tag detector and SEIKO's support state, and
its own hands through the integrator's pose commands, as the person it stands in for does
(docs/architecture.md §Data flow).
"""
from __future__ import annotations

import typing
from common import signals


def connect_operator(builder, parts, integrator, demo, *, tags: typing.Iterable[int],
                     hands: typing.Iterable[str] = signals.HANDS) -> None:
    """Connects the tags' pose and τ, the right hand's contact state and the `hands`' pose
    commands to the demonstrator's inputs of the same names."""
    for tid in tags:
        for sig in ("pose", "tau"):
            builder.Connect(parts.detector.GetOutputPort(f"tag_{tid}.{sig}"),
                            demo.GetInputPort(f"tag_{tid}.{sig}"))
    builder.Connect(parts.whole_body.retargeting.GetOutputPort("right_hand.contact_state"),
                    demo.GetInputPort("right_hand.contact_state"))
    for hand in hands:
        builder.Connect(integrator.GetOutputPort(signals.pose_command(hand)),
                        demo.GetInputPort(signals.pose_command(hand)))
