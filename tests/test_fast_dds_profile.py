"""The nodes' Fast DDS profile: a 250 ms writer heartbeat, set only when the user set no profiles file."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import pytest

pytest.importorskip("rclpy")

from selftrig_ros.nodes.runtime import FAST_DDS_PROFILES_ENV, use_fast_dds_profile  # noqa: E402

NS = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}


def test_the_shipped_profile_is_set_and_gives_every_writer_a_250_ms_heartbeat():
    environ: dict[str, str] = {}
    use_fast_dds_profile(environ)
    root = ET.parse(environ[FAST_DDS_PROFILES_ENV[0]]).getroot()
    writer = root.find("p:data_writer", NS)
    assert writer is not None and writer.get("is_default_profile") == "true"
    period = writer.find("p:times/p:heartbeatPeriod", NS)
    assert (int(period.find("p:sec", NS).text), int(period.find("p:nanosec", NS).text)) == (0, 250_000_000)


@pytest.mark.parametrize("environ", [{"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
                                     {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
                                     {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}])
def test_a_profiles_file_of_the_user_or_another_rmw_is_left_alone(environ):
    before = dict(environ)
    use_fast_dds_profile(environ)
    assert environ == before
