"""Every socket of every node is on the loopback or a multicast group: nothing on 0.0.0.0 or another interface.

What was observed and how to open the graph deliberately: docs/network-exposure.md.
"""

from __future__ import annotations

import ipaddress
import os
from collections import namedtuple

import psutil
from hexapole_msgs.msg import BeadPosition

from hexapole_common.ros_conventions import CONTROL_QOS, TOPIC_BEAD_POSITION
from hexapole_bringup.graph import SIMULATOR, Graph

LOOPBACK = ipaddress.ip_address("127.0.0.1")
MULTICAST = ipaddress.ip_network("224.0.0.0/4")


def exposed(connections) -> list:
    """Sockets (psutil sconn) whose local address is neither 127.0.0.1 nor IPv4 multicast, or whose peer is."""
    def allowed(address) -> bool:
        ip = ipaddress.ip_address(address.ip)
        return ip == LOOPBACK or ip in MULTICAST

    return [c for c in connections if not allowed(c.laddr) or (c.raddr and not allowed(c.raddr))]


def test_exposure_check_flags_every_other_address():
    Conn = namedtuple("Conn", "laddr raddr")
    Addr = namedtuple("Addr", "ip port")
    fine = [Conn(Addr("127.0.0.1", 7000), ()), Conn(Addr("239.255.0.1", 7650), ())]
    bad = [Conn(Addr(ip, 7400), ()) for ip in ("0.0.0.0", "192.0.2.2", "127.0.0.2", "::", "::1", "ff02::1")]
    bad.append(Conn(Addr("127.0.0.1", 7000), Addr("192.0.2.3", 7400)))
    assert exposed(fine) == [] and exposed(bad) == bad


def test_every_node_socket_is_local(probe, params_file, tmp_path):
    path = params_file({SIMULATOR: {"seed": 5, "min_position_subscribers": 3}})
    positions = probe.collect(BeadPosition, TOPIC_BEAD_POSITION, CONTROL_QOS)
    with Graph(path, tmp_path / "logs") as graph:
        probe.wait_for(lambda: len(positions) >= 50, 120, "the loop running")
        pids = {name: node.process.pid for name, node in graph.nodes.items()}
        pids["test probe"] = os.getpid()  # a participant configured like scripts and recorders
        sockets = {name: psutil.Process(pid).net_connections(kind="inet") for name, pid in pids.items()}
        assert all(graph.running().values())
    for name, connections in sockets.items():
        assert exposed(connections) == [], f"{name}: {exposed(connections)}"
        local = {ipaddress.ip_address(c.laddr.ip) for c in connections}
        assert LOOPBACK in local, f"{name} has no loopback socket: the check saw nothing ({connections})"
        assert any(ip in MULTICAST for ip in local), f"{name}: no multicast discovery socket ({connections})"
