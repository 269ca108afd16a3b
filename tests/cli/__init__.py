"""Tests of the command line (etc_envs/cli.py): commands, exit statuses, staging folders."""
