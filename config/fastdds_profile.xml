<?xml version="1.0" encoding="UTF-8" ?>
<!--
  The Fast DDS profile of lockstep runs (README, "DDS tuning"): `experiment` gives it to the
  processes of a lockstep run, and the test suite to every process it starts (test/conftest.py),
  unless the user chose a profile file (FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE
  set, or a DEFAULT_FASTRTPS_PROFILES.xml in the working directory): dsdm_driver/dds_profile.py.
  Nodes started by hand, and realtime runs, keep Fast DDS's defaults.

  Only one value differs from Fast DDS's own defaults: the heartbeat period of reliable writers,
  100 ms instead of 3 s. A reliable reader acknowledges what it has (and asks again for what it
  lost) when a heartbeat arrives, so with 3 s
    - a reader that lost samples under load (a recorder whose shared-memory port was full) got
      them repaired seconds later, and
    - a writer that waits before exiting until every reader has acknowledged its last samples
      (the lockstep sim at the end of a run, the driver's State stream at shutdown) waited up
      to 3 s for nothing: measured 2.6 s per lockstep experiment.
  Why not in realtime: on the 1 kHz path it cost nothing measurable (bench.driver, alternated),
  but in bench.watchdog the gap between the probe's last feedback and a kill of the realtime sim
  reached 32-59 ms in 4 of 20 kills with it and at most 21 ms in 20 without, and three kills
  (of 45 with it, none of 35 without) measured 742-815 ms from the sim's last sample to the
  fail-safe: the driver faulted after 500.3 ms of silence, but the sim had gone silent before it
  was killed. Not understood, so not shipped there.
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
