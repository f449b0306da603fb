"""The mission runner (`kestrel-mission PLAN`): a QGroundControl plan flown on the Kestrel SITL
and reported. Rooms: planfile (reading and checking a plan), flying (on its own SITL, held),
attached (on a SITL someone else runs), measure (cross-track, the picture), cli (the command)."""
