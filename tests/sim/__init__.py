"""Tests of the core, etc_envs/sim/: simulator, links, channel, twin, dynamics, sparse, fast."""
