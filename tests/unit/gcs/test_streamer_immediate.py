"""SetpointStreamer.send_now: a fresh command leaves at once, without exceeding the stream rate."""

import asyncio

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs.core import clock
from gcs.core.types import Setpoint, VehicleState
from gcs.flight.streamer import SetpointStreamer
from gcs.link.codec import Autopilot


class _Link:
    def __init__(self):
        self.mav = mavlink.MAVLink(None, srcSystem=245, srcComponent=190)
        self.sent = []

    def send(self, msg):
        self.sent.append((asyncio.get_running_loop().time(), msg))


class _Session:
    def __init__(self):
        self.link = _Link()
        self.link_ok = True
        self.autopilot = Autopilot.PX4
        self.target_system, self.target_component = 1, 1
        self.state = VehicleState(t_s=0.0, pos_ned_m=(0.0, 0.0, -5.0))

    @staticmethod
    def to_vehicle_frame(sp):  # the flight frame's origin is the autopilot's local origin here
        return sp


def test_send_now_sends_immediately_and_restarts_the_schedule():
    async def main():
        loop = asyncio.get_running_loop()
        s = _Session()
        st = SetpointStreamer(s, rate_hz=20.0)
        st.enable()
        task = asyncio.create_task(st.run())
        st.submit(Setpoint(t_s=loop.time(), vel_ned_m_s=(1.0, 0.0, 0.0), yaw_rad=0.0))
        await asyncio.sleep(0.32)  # mid-period
        t_cmd = loop.time()
        st.submit(Setpoint(t_s=t_cmd, vel_ned_m_s=(0.0, 2.0, 0.0), yaw_rad=0.0))
        assert st.send_now() is True
        same = st.send_now()  # nothing new since: nothing sent
        burst = []
        for k in range(30):  # a burst of new commands: the rate share caps it
            st.submit(Setpoint(t_s=t_cmd, vel_ned_m_s=(0.0, 2.0 + k * 1e-3, 0.0), yaw_rad=0.0))
            burst.append(st.send_now())
        await asyncio.sleep(1.0)
        task.cancel()
        return t_cmd, s.link.sent, st, burst, same

    t_cmd, sent, st, burst, same = clock.run(main(), float("inf"))
    assert same is False
    first_new = next(t for t, m in sent if m.vy > 1.5)
    assert first_new == t_cmd  # no wait for the next stream tick
    times = [t for t, _ in sent]
    after = [t for t in times if t > t_cmd]
    assert after and abs(after[0] - t_cmd - 0.05) < 1e-6  # the schedule restarted from the immediate send
    assert st.immediate_sends == 1 + sum(burst) and sum(burst) == 4  # 20 Hz x 25 % = 5 per second
    for t0 in times:  # over any 1 s window: the rate plus its share
        assert sum(1 for t in times if t0 <= t < t0 + 1.0) <= 20 * 1.25 + 1
