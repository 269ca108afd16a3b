"""Tests of etc_envs/topology/ (graphs, io, presets, sparse-built topologies)."""
