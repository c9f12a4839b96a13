"""What a viewer shows of the robot and its task: marker shapes (pure, :mod:`.geometry`)."""
