"""The paper's embedded test (Sect. III), written once: what ``mbmarl bench deploy``, its
command line and the reproduction's ``embedded`` cell take by default. Imports nothing, so the
command line can read it while it builds its parser."""

EMBEDDED_TEST = {"missions": 500, "agents": 6, "comm_loss": 0.8, "switch_interval": 2,
                 "seconds_per_mission": 78.7, "device": "NVIDIA Jetson TX2"}
