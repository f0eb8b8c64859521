<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS defaults of the DSDM processes (README, "DDS tuning"). Applied by every DSDM node when
  the user has not chosen a profile file (FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE
  unset, no DEFAULT_FASTRTPS_PROFILES.xml in the working directory): dsdm_driver/dds_profile.py.

  Only one value differs from Fast DDS's own defaults: the heartbeat period of reliable writers,
  100 ms instead of 3 s. A reliable reader acknowledges what it has (and asks again for what it
  lost) when a heartbeat arrives, so with 3 s
    - a reader that lost samples under load (a recorder whose shared-memory port was full) got
      them repaired seconds later, and
    - a writer that waits before exiting until every reader has acknowledged its last samples
      (the lockstep sim at the end of a run, the driver's State stream at shutdown) waited up
      to 3 s for nothing: measured 2.6 s per lockstep experiment.
  Measured cost at 100 ms on the 1 kHz path: none (bench.driver, driver CPU per cycle and the
  Fast DDS event thread's share unchanged within the run-to-run spread).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <data_writer profile_name="dsdm_default_data_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod>
        <sec>0</sec>
        <nanosec>100000000</nanosec>   <!-- [ns] 100 ms -->
      </heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
