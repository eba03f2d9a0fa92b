"""Velocity fields in time: sampling, RK integration, the history window, streamed sequences, in-betweens.

Builds on :mod:`vdbflow.io` and :mod:`vdbflow.core`.
"""
