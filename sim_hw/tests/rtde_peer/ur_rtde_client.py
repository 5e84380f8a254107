"""Drives the simulated UR5 with the real ur-rtde client; prints one JSON object.

Usage: ur_rtde_client.py HOST DASHBOARD_PORT
"""
import json
import sys
import time

import dashboard_client
import rtde_io
import rtde_receive

host = sys.argv[1]
dash_port = int(sys.argv[2])
out = {}

r = rtde_receive.RTDEReceiveInterface(host)
out["receive_connected"] = r.isConnected()
out["actual_q"] = list(r.getActualQ())
out["actual_tcp_pose"] = list(r.getActualTCPPose())
out["robot_mode"] = r.getRobotMode()
out["safety_mode"] = r.getSafetyMode()
out["runtime_state"] = r.getRuntimeState()
out["timestamp"] = r.getTimestamp()

io = rtde_io.RTDEIOInterface(host)
out["set_output"] = io.setStandardDigitalOut(3, True)
deadline = time.time() + 3.0
bits = r.getActualDigitalOutputBits()
while not bits & (1 << 3) and time.time() < deadline:
    time.sleep(0.01)
    bits = r.getActualDigitalOutputBits()
out["digital_output_bits"] = bits
io.disconnect()
r.disconnect()

d = dashboard_client.DashboardClient(host, dash_port)
d.connect()
out["dashboard_connected"] = d.isConnected()
out["polyscope_version"] = d.polyscopeVersion()
out["robotmode"] = d.robotmode()
out["safetystatus"] = d.safetystatus()
out["programState"] = d.programState()
d.loadURP("cell.urp")
out["loaded"] = d.getLoadedProgram()
d.closeSafetyPopup()
out["running"] = d.running()
d.disconnect()

print(json.dumps(out))
