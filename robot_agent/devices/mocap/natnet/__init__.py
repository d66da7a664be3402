"""OptiTrack NatNet motion capture: the NatNet 3.x codec (protocol), the pose source with its recording variant, opener and probe (source), the [mocap] checks for source = "natnet" (config)."""
