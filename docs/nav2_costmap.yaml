# A nav2 local costmap fed by waterseg: free space (LaserScan) clears and marks along each bearing, the
# obstacle points (PointCloud2) mark. Both are published in waterseg's `water` frame; nav2 needs the TF from
# its global frame to it (waterseg publishes water -> camera on /tf; your robot publishes base_link ->
# camera, which connects them). Topics as `waterseg run --out-bag` and `python -m waterseg.ros2` name them,
# under the default namespace /waterseg.
local_costmap:
  local_costmap:
    ros__parameters:
      update_frequency: 10.0
      publish_frequency: 5.0
      global_frame: odom
      robot_base_frame: base_link
      rolling_window: true
      width: 80
      height: 80
      resolution: 0.5
      plugins: ["obstacle_layer", "inflation_layer"]
      obstacle_layer:
        plugin: "nav2_costmap_2d::ObstacleLayer"
        enabled: true
        observation_sources: free_space obstacle_points
        free_space:
          topic: /waterseg/free_space
          data_type: "LaserScan"
          sensor_frame: water
          marking: true
          clearing: true
          # +inf ranges (free to range_max) clear the whole bearing
          inf_is_valid: true
          obstacle_max_range: 60.0
          raytrace_max_range: 100.0
          min_obstacle_height: -1.0
          max_obstacle_height: 5.0
        obstacle_points:
          topic: /waterseg/obstacle_points
          data_type: "PointCloud2"
          sensor_frame: water
          marking: true
          clearing: false
          obstacle_max_range: 60.0
          min_obstacle_height: -1.0
          max_obstacle_height: 10.0
      inflation_layer:
        plugin: "nav2_costmap_2d::InflationLayer"
        cost_scaling_factor: 3.0
        inflation_radius: 3.0
