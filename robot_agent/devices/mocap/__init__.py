"""Motion capture: the NatNet codec (natnet) and the pose sources, NatNet, Qualisys and Zenoh (sources)."""
