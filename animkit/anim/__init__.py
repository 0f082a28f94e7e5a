"""Skeletons, animation clips, skinning (LBS, DQS, CoR) and blend shapes."""
