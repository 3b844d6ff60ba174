"""Scoring: the tasks' evaluators (``evaluator`` protocol, detection / segmentation / rendering) and the
official-format result writers and devkit runners they use (nuScenes detection and lidarseg)."""
