"""The viewer agent: the rerun bridge (bridge), its core that turns bus messages into rerun entities (core),
the 3-D robot (robot3d), the blueprint and the sinks (spawn, gRPC, file). `dyret view` is dyret/view.py."""
