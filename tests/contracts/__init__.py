"""Tests of public contracts and house rules.

Packaging, CLI JSON keys, pinned figures, vocabulary, the light root, the README, hostile
input and security, the layering and this suite's own layout.
"""
