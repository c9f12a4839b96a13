"""Wire-level helpers of the 1 kHz control streams: pure modules, no rclpy.

* ``cdr``: template encoders and caching decoders of the serialized (CDR) JointState, WrenchStamped,
  ArmTargets and JointImpedanceCommand, so the control nodes publish and take bytes instead of building
  Python messages at every tick (the wire format is unchanged).
"""
