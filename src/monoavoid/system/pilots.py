"""Pilots the evaluation harness flies. The scripted ones live in `monoavoid.sim.pilots` (no torch, usable by
data collection); learned and hybrid pilots join them here."""

from monoavoid.sim.pilots import MIDDLE_ROWS, DepthDodgePilot, Pilot, StraightPilot, column_bearings_rad, make_pilot

__all__ = ["MIDDLE_ROWS", "DepthDodgePilot", "Pilot", "StraightPilot", "column_bearings_rad", "make_pilot"]
