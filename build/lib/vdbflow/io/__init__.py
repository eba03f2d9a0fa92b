"""File formats: the .vdb codec (:mod:`.vdb`), motion.json (:mod:`.manifest`), key-frame input (:mod:`.keyframes`).

Builds on :mod:`vdbflow.core` only.
"""
