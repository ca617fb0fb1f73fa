"""A stand-in AirSim simulator for tests: a msgpack-rpc server on 127.0.0.1 that answers the
calls `ciphernav.sim.airsim` makes, with the encodings Cosys-AirSim's RPC adaptors use (structs
as maps of their field names, floats as float32), so the real `cosysairsim` client and the real
wire protocol are exercised.

Its physics is a point that moves with the commanded body-frame velocity: while paused only
simContinueForTime advances the clock; running, a velocity command flies its duration at once.
Every call is recorded in order in `calls` as (method, params). It listens only on loopback,
serves only while inside its `with` block, and stops by itself after `lifetime` seconds.
"""

from __future__ import annotations

import math
import socket
import socketserver
import threading
from typing import Any

import msgpack
import numpy as np

NS = 1_000_000_000


def _vec(v: np.ndarray) -> dict[str, float]:
    return {"x_val": float(v[0]), "y_val": float(v[1]), "z_val": float(v[2])}


def _quat_yaw(yaw: float) -> dict[str, float]:
    return {"w_val": math.cos(yaw / 2), "x_val": 0.0, "y_val": 0.0, "z_val": math.sin(yaw / 2)}


class FakeAirSim:
    """The simulator: canned depth image `depth` (h, w) float32, start heading `yaw` (rad),
    an obstacle across the flight path at `obstacle` metres ahead of the spawn point."""

    def __init__(self, depth: np.ndarray, yaw: float = 0.0, obstacle: float | None = None,
                 takeoff_height: float = 3.0, lifetime: float = 60.0) -> None:
        self.depth = np.asarray(depth, np.float32)
        self.yaw, self.obstacle, self.takeoff_height = yaw, obstacle, takeoff_height
        self.lifetime = lifetime
        self.min_client_version = 4
        self.calls: list[tuple[str, list[Any]]] = []
        self.connections = 0
        self.paused = False
        self.clock = 0
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._sockets: set[socket.socket] = set()
        self._place()
        fake = self

        class Handler(socketserver.BaseRequestHandler):
            def handle(self) -> None:
                fake._serve(self.request)

        self._server = socketserver.ThreadingTCPServer(("127.0.0.1", 0), Handler,
                                                       bind_and_activate=True)
        self._server.daemon_threads = True
        self.port: int = self._server.server_address[1]

    # -- lifecycle -------------------------------------------------------------------------
    def __enter__(self) -> FakeAirSim:
        threading.Thread(target=self._server.serve_forever, kwargs={"poll_interval": 0.05},
                         daemon=True).start()
        self._timer = threading.Timer(self.lifetime, self.stop)
        self._timer.daemon = True
        self._timer.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._timer.cancel()
        self.stop()

    def stop(self) -> None:
        if self._stop.is_set():
            return
        self._stop.set()
        self._server.shutdown()
        self._server.server_close()
        for sock in list(self._sockets):
            sock.close()

    def methods(self) -> list[str]:
        """The names of the calls seen so far, in order."""
        return [m for m, _ in self.calls]

    # -- wire ------------------------------------------------------------------------------
    def _serve(self, sock: socket.socket) -> None:
        self._sockets.add(sock)
        self.connections += 1
        sock.settimeout(0.2)
        unpacker = msgpack.Unpacker()
        packer = msgpack.Packer(use_single_float=True)
        while not self._stop.is_set():
            try:
                data = sock.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            unpacker.feed(data)
            for kind, msgid, method, params in unpacker:
                assert kind == 0, "the client sends requests only"
                with self._lock:
                    self.calls.append((method, list(params)))
                    try:
                        reply = [1, msgid, None, getattr(self, f"rpc_{method}")(*params)]
                    except Exception as exc:  # the error travels to the client, as rpclib's
                        reply = [1, msgid, f"{type(exc).__name__}: {exc}", None]
                sock.sendall(packer.pack(reply))
        self._sockets.discard(sock)

    # -- physics ---------------------------------------------------------------------------
    def _place(self) -> None:
        self.position = np.zeros(3)  # NED, on the ground at the spawn point
        self.command = np.zeros(3)
        self.command_left = 0.0
        self.collision_stamp = self.clock  # resting on the ground counts as a contact

    def _fly(self, seconds: float) -> None:
        t = min(seconds, self.command_left)
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        vx, vy, vz = self.command
        self.position += t * np.array([vx * c - vy * s, vx * s + vy * c, vz])
        self.command_left -= t
        self.clock += round(seconds * NS)
        ahead = self.position[0] * c + self.position[1] * s
        if self.obstacle is not None and ahead >= self.obstacle:
            self.collision_stamp = self.clock

    # -- the RPC methods (names and parameters as Cosys-AirSim's server binds them) ---------
    def rpc_ping(self) -> bool:
        return True

    def rpc_getServerVersion(self) -> int:
        return 4

    def rpc_getMinRequiredClientVersion(self) -> int:
        return self.min_client_version

    def rpc_reset(self) -> None:
        self._place()

    def rpc_enableApiControl(self, is_enabled: bool, vehicle_name: str) -> None:
        return None

    def rpc_armDisarm(self, arm: bool, vehicle_name: str) -> bool:
        return True

    def rpc_simPause(self, is_paused: bool) -> None:
        self.paused = bool(is_paused)

    def rpc_takeoff(self, timeout_sec: float, vehicle_name: str) -> bool:
        if self.paused:
            raise RuntimeError("take-off in a paused simulation never finishes")
        self.position[2] = -self.takeoff_height
        self.clock += 2 * NS
        return True

    def rpc_moveByVelocityBodyFrame(self, vx: float, vy: float, vz: float, duration: float,
                                    drivetrain: int, yaw_mode: dict, vehicle_name: str) -> bool:
        self.command = np.array([vx, vy, vz], dtype=float)
        self.command_left = duration
        if not self.paused:
            self._fly(duration)
        return True

    def rpc_simContinueForTime(self, seconds: float) -> None:
        if not self.paused:
            raise RuntimeError("simContinueForTime needs a paused simulation")
        self._fly(seconds)

    def rpc_getMultirotorState(self, vehicle_name: str) -> dict[str, Any]:
        zero = _vec(np.zeros(3))
        return {
            "collision": self.rpc_simGetCollisionInfo(vehicle_name),
            "kinematics_estimated": {
                "position": _vec(self.position), "orientation": _quat_yaw(self.yaw),
                "linear_velocity": zero, "angular_velocity": zero,
                "linear_acceleration": zero, "angular_acceleration": zero,
            },
            "gps_location": {"latitude": 47.64, "longitude": -122.14, "altitude": 122.0},
            "timestamp": self.clock,
            "landed_state": int(self.position[2] < 0),
            "rc_data": {"timestamp": 0, "pitch": 0.0, "roll": 0.0, "throttle": 0.0, "yaw": 0.0,
                        "left_z": 0.0, "right_z": 0.0, "switches": 0, "vendor_id": "",
                        "is_initialized": False, "is_valid": False},
        }

    def rpc_simGetCollisionInfo(self, vehicle_name: str) -> dict[str, Any]:
        zero = _vec(np.zeros(3))
        return {"has_collided": True, "penetration_depth": 0.0,
                "time_stamp": self.collision_stamp, "normal": zero, "impact_point": zero,
                "position": _vec(self.position), "object_name": "Ground", "object_id": -1}

    def rpc_simGetImages(self, requests: list[dict], vehicle_name: str) -> list[dict]:
        h, w = self.depth.shape
        zero, unit = _vec(np.zeros(3)), _quat_yaw(0.0)
        return [{
            "image_data_uint8": b"",
            "image_data_float": self.depth.ravel().tolist() if r["pixels_as_float"] else [],
            "camera_position": zero, "camera_name": r["camera_name"],
            "camera_orientation": unit, "time_stamp": self.clock, "message": "",
            "pixels_as_float": r["pixels_as_float"], "compress": r["compress"],
            "width": w, "height": h, "image_type": r["image_type"],
        } for r in requests]
