# selection_recorder_node parameters (--ros-args --params-file config/selection_recorder_node.yaml -p bag:=runs/NAME/bag)
selection_recorder_node:
  ros__parameters:
    bag: ""                 # required: output bag directory (must not exist)
    flush_period_s: 1.0     # close the chunk + flush every second: SIGKILL loses at most this much
    stop_after_replay: false
    drain_timeout_s: 10.0
    stats_json: ""
    depth: 1000
