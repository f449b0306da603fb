"""Kestrel's evaluation: the thesis's chapter 4 (PID against the LQ-servo, under initial
conditions, disturbances, wind and model error) flown on the two-process SITL. See
docs/EVALUATION.md; the command is tools/evaluate.py."""
