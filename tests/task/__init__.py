"""Tests of the task: actions.py, observation.py, reward.py, task.py, scenarios.py."""
