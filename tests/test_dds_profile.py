"""The Fast DDS profile a node process chooses (nodes.dds_profile) and the shipped files themselves."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from selftrig_ros.core.paths import fast_dds_profiles_dir
from selftrig_ros.nodes.dds_profile import (GRAPH_PROFILE, PROFILES_ENV, RECORDER_LOCALHOST_PROFILE, RECORDER_PROFILE,
                                            apply_fast_dds_environment, discovery_range, fast_dds_environment)

NS = {"p": "http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles"}
DIRECTORY = Path("/profiles")


def _chosen(environ: dict[str, str], *, recorder: bool) -> dict[str, str]:
    return fast_dds_environment(environ, recorder=recorder, profiles_dir=DIRECTORY)


@pytest.mark.parametrize("scope", ["LOCALHOST", "SUBNET", "SYSTEM_DEFAULT", "OFF", None])
def test_every_node_but_the_recorder_takes_the_graph_profile_and_nothing_else(scope):
    environ = {} if scope is None else {"ROS_AUTOMATIC_DISCOVERY_RANGE": scope}
    assert _chosen(environ, recorder=False) == {PROFILES_ENV[0]: str(DIRECTORY / GRAPH_PROFILE)}


def test_the_recorder_under_localhost_is_subnet_over_loopback_udp_with_its_own_profile():
    expected = {PROFILES_ENV[0]: str(DIRECTORY / RECORDER_LOCALHOST_PROFILE), "ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET",
                "ROS_STATIC_PEERS": "127.0.0.1"}
    assert _chosen({"ROS_AUTOMATIC_DISCOVERY_RANGE": "localhost"}, recorder=True) == expected
    # The deprecated variable is unset: rcl would honour its 1 over the range, and warns about any value.
    assert _chosen({"ROS_LOCALHOST_ONLY": "1"}, recorder=True) == {**expected, "ROS_LOCALHOST_ONLY": None}


@pytest.mark.parametrize("environ, profile", [
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SUBNET"}, RECORDER_PROFILE),
    ({}, RECORDER_PROFILE),  # Jazzy's default range is SUBNET
    ({"ROS_LOCALHOST_ONLY": "0"}, RECORDER_PROFILE),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "SYSTEM_DEFAULT"}, RECORDER_PROFILE),
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "OFF"}, GRAPH_PROFILE),  # no discovery: nothing to choose
    # Static peers on other hosts under LOCALHOST: a loopback-only recorder could not reach them.
    ({"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_STATIC_PEERS": "192.168.1.7"}, GRAPH_PROFILE),
])
def test_the_recorder_elsewhere_changes_only_its_profile(environ, profile):
    assert _chosen(environ, recorder=True) == {PROFILES_ENV[0]: str(DIRECTORY / profile)}


@pytest.mark.parametrize("environ", [{"FASTRTPS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
                                     {"FASTDDS_DEFAULT_PROFILES_FILE": "/etc/mine.xml"},
                                     {"FASTDDS_BUILTIN_TRANSPORTS": "LARGE_DATA"},
                                     {"RMW_IMPLEMENTATION": "rmw_cyclonedds_cpp"}])
@pytest.mark.parametrize("recorder", [False, True])
def test_a_users_fast_dds_configuration_or_another_rmw_is_left_alone(environ, recorder):
    before = dict(environ)
    assert apply_fast_dds_environment(recorder=recorder, environ=environ) == {}
    assert environ == before


def test_apply_sets_and_unsets_what_it_chose():
    environ = {"ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST", "ROS_LOCALHOST_ONLY": "0"}
    changes = apply_fast_dds_environment(recorder=True, environ=environ)
    assert environ == {name: value for name, value in changes.items() if value is not None}
    assert "ROS_LOCALHOST_ONLY" not in environ and Path(environ[PROFILES_ENV[0]]).is_file()


def test_the_discovery_range_is_read_as_rcl_reads_it():
    assert discovery_range({}) == "SUBNET"
    assert discovery_range({"ROS_LOCALHOST_ONLY": "1"}) == "LOCALHOST"
    assert discovery_range({"ROS_AUTOMATIC_DISCOVERY_RANGE": " subnet ", "ROS_LOCALHOST_ONLY": "1"}) == "SUBNET"


def _parse(name: str) -> ET.Element:
    return ET.parse(fast_dds_profiles_dir() / name).getroot()


def _heartbeat_ns(root: ET.Element) -> int:
    writer = root.find("p:data_writer", NS)
    assert writer is not None and writer.get("is_default_profile") == "true"
    period = writer.find("p:times/p:heartbeatPeriod", NS)
    return int(period.findtext("p:sec", namespaces=NS)) * 10**9 + int(period.findtext("p:nanosec", namespaces=NS))


@pytest.mark.parametrize("name", [GRAPH_PROFILE, RECORDER_PROFILE, RECORDER_LOCALHOST_PROFILE])
def test_every_shipped_profile_sets_the_100_ms_writer_heartbeat(name):
    assert _heartbeat_ns(_parse(name)) == 100_000_000


def test_the_graph_profile_keeps_fast_dds_transports():
    assert _parse(GRAPH_PROFILE).find("p:participant", NS) is None
    assert _parse(GRAPH_PROFILE).find("p:transport_descriptors", NS) is None


@pytest.mark.parametrize("name, whitelist", [(RECORDER_PROFILE, []), (RECORDER_LOCALHOST_PROFILE, ["127.0.0.1"])])
def test_the_recorder_profiles_are_udp_only(name, whitelist):
    root = _parse(name)
    participant = root.find("p:participant", NS)
    assert participant is not None and participant.get("is_default_profile") == "true"
    assert participant.findtext("p:rtps/p:useBuiltinTransports", namespaces=NS) == "false"
    used = [t.text for t in participant.iterfind("p:rtps/p:userTransports/p:transport_id", NS)]
    descriptors = {d.findtext("p:transport_id", namespaces=NS): d
                   for d in root.iterfind("p:transport_descriptors/p:transport_descriptor", NS)}
    assert [descriptors[t].findtext("p:type", namespaces=NS) for t in used] == ["UDPv4"]
    udp = descriptors[used[0]]
    assert [a.text for a in udp.iterfind("p:interfaceWhiteList/p:address", NS)] == whitelist
    assert int(udp.findtext("p:maxInitialPeersRange", namespaces=NS)) == 32
