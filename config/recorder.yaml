# recorder_node defaults (coman_valve_ros/nodes/recorder_node.py PARAMETERS, from recording.config.RecordingConfig
# and recording.writer.RecorderOptions; test/test_foundation_parameters.py keeps them equal).
# Run: recorder_node --ros-args --params-file config/recorder.yaml [-p run_name:=my_run]
recorder_node:
  ros__parameters:
    use_sim_time: true              # log times on the sim clock (sim_node publishes /clock)
    output_dir: bags                # relative paths are relative to the working directory
    run_name: ''                    # '' = run_<YYYYmmdd_HHMMSS>; the bag is <output_dir>/<run_name>/
    include: ['/coman/**', '/clock', '/tf', '/tf_static', '/robot_description']
      # patterns: '**' any depth, '*' one name level, '?' one character; /tf*, /robot_description: the robot's frames
    exclude: ['']                   # e.g. ['/coman/camera/depth/**']; empty entries are ignored
    # Max rate per topic on the bag time axis, '<pattern>=<Hz>' (first match wins). An RGB-D frame pair
    # is ~2 MB, so camera streams are kept at 2 Hz; control topics are recorded in full.
    rate_limits: ['/coman/camera/**=2.0', '/coman/perception/overlay=2.0']
    compression: zstd               # MCAP chunk compression: zstd | lz4 | none
    chunk_size: 4194304             # [B] uncompressed chunk size that triggers a write
    flush_period: 1.0               # [s] SIGKILL loses at most the last flush_period (+0.1 s) of data
    fsync: false                    # true: also fsync at each flush (survives power loss)
    discovery_period: 0.5           # [s] graph polling for topics that appear later
    queue_depth: 1000               # subscription history depth per topic
    publish_times: true             # DDS source timestamps + sequence numbers as rosbag2 stores them; false:
                                    # publish time = log time, ~3x cheaper per message (EventsExecutor)
    include_hidden_topics: false    # hidden topics (e.g. action _action/feedback) are skipped, as rosbag2 does
