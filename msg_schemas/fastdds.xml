<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults for the stack's nodes (msg_schemas.rosnode.init loads it unless
     FASTRTPS_DEFAULT_PROFILES_FILE names another file). QoS stays the contract's: rmw_fastrtps
     applies each endpoint's ROS QoS over these defaults.

     nackSupressionDuration: Fast DDS's default (0) arms a timer per matched reader after every
     sample sent, which wakes the writer's event thread once per sample and reader (12 wake-ups a
     control step, about a tenth of the loop's CPU). With 50 ms the timer stays armed while a
     step runs, so it fires 20 times a second instead. Delivery is as reliable as before: a
     reader's NACK for a sample sent in the last 50 ms is answered once that time is over.

     heartbeatPeriod: how often a writer with unacknowledged samples asks its readers what they
     miss. Fast DDS's default (3 s) left a reader that fell behind (a recorder stopped or starved
     while the loop ran on: its shared-memory port overflows and samples must be sent again) more
     than 5 s short of the steps that ran; at 100 ms it catches up within a second. The cost, a
     heartbeat per writer every 100 ms while it has samples not yet acknowledged, is some 100
     wake-ups a second against some 20,000 for the loop's steps (bench/closed_loop_speed.py
     shows no change). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="ewh_default_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
      <nackSupressionDuration><sec>0</sec><nanosec>50000000</nanosec></nackSupressionDuration>
    </times>
  </data_writer>
</profiles>
