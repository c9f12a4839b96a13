# console_node defaults (coman_valve_ros/nodes/console_node.py PARAMETERS; test/test_foundation_parameters.py
# checks they agree). Run: console_node --ros-args --params-file config/console.yaml, then open the URL it logs.
console_node:
  ros__parameters:
    use_sim_time: true
    host: 127.0.0.1                     # address the console listens on (0.0.0.0: every interface)
    port: 8080                          # TCP port of the console (0: any free port, logged)
    extra_origins: ['']                 # origins besides http://<host>:<port> allowed to command ('' ignored)
    update_rate: 10.0                   # [Hz wall] page refresh rate of the state and the 3D view
    cloud_rate: 2.0                     # [Hz wall] point cloud and camera overlay rate
    cloud_stride: 6                     # every n-th depth pixel in each direction goes into the cloud
    cloud_max_range: 3.0                # [m] depth returns beyond this are left out of the cloud
    command_timeout: 2.0                # [s wall] longest wait for the executor to publish a command
