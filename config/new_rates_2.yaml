# New arrival rates 2 (generalisation test, SPEC.md), in the ROS parameter-file layout. Every node reads the shared
# section; UE nodes pick their own entry of the lists by ue_id. Use it as
#   ros2 run unvail_ue ue_node --ros-args --params-file config/paper.yaml -p ue_id:=0 -r __node:=ue_0
#   unvail emulate --config config/paper.yaml
/**:
  ros__parameters:
    use_sim_time: true
    name: new_rates_2
    seed: 0
    runs: 10
    frames: 50
    events_per_frame: 1000
    ue_count: 5
    arrival_rates: [14.0, 11.0, 4.0, 5.0, 3.0]
    ue_sectors: [27, 5, 22, 10, 25]
    placement: fixed
    uav_start_sector: 11
    sector_count: 36
    queue_limit: 200
    packets_per_frame: 220
    service_rate: 6.0
    packet_length: 100000
    start_time: 5.0
    decision_delay: 0.015
    transmission_energy: 0.005
    move_energy: 0.1
    switch_energy: 1.0
    battery_min: 40000.0
    battery_max: 50000.0
    overflow_margin: 40
    service_threshold: 75
    orbit_radius: 50.0
    orbit_altitude: 50.0
    cell_radius: 100.0
    mobility_sigma: 0.5
uav:
  ros__parameters:
    policy: expert
    model_path: ""
