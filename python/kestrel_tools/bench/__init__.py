"""The benchmarks behind the README's and docs/EVALUATION.md's performance figures (figures, never
asserted by a test), one room each: sitl (the two-process SITL: lockstep, start-up, CPU and
memory, instances side by side), evaluation (the plant alone, the lockstep at two rates, real
time, campaigns), gcs_flood (the ground-station links under a flood). `kestrel-bench NAME` (cli)."""
