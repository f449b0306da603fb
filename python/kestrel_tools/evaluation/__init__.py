"""Kestrel's evaluation: the thesis's chapter 4 (PID against the LQ-servo, under initial
conditions, disturbances, wind and model error) flown on the two-process SITL. See
docs/EVALUATION.md; the command is `kestrel-evaluate` (cli). Rooms: scenarios (S1-S7 and the jobs),
flight (one flight), metrics (figures from the truth log), report and thesis (tables, plots, the
thesis's numbers), gps_drift (S4's error split in two: `kestrel-gps-drift`)."""
