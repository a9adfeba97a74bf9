#!/usr/bin/env python3
"""Writes a sensor log (CSV, see the README "Sensor logs") as a ROS 2 bag with the reference
implementation of the format: the Python `mcap` and `mcap-ros2-support` packages
(`pip install mcap mcap-ros2-support`). Independent of the Rust writer: only the topic and
message conventions are shared (README, "ROS 2 bags").

    python3 assets/bags/make_fixture.py assets/multilateration.toml \
        assets/bags/multilateration_2s5.csv assets/bags/multilateration_2s5.mcap

Conventions: a sample of SENSOR received by SYSTEM on /SYSTEM/SENSOR, stamped with its
measurement time, logged at its arrival; pose -> geometry_msgs/PoseStamped, position ->
geometry_msgs/PointStamped, orientation -> sensor_msgs/Imu, distance / yaw / height / state
-> sensor_msgs/JointState (joint name = the sensor); frame ids = the observation's `from`
frame. Truth rows -> tf2_msgs/TFMessage on /truth/tf; topology changes -> std_msgs/String on
/model/changes (the row's fields after its time). The attachment `scenarios/exact_times`
keeps each message's exact arrival and stamp (little-endian float64) and its batch flag.
Uncompressed chunks.
"""
import struct
import sys
import tomllib

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

TIME = "int32 sec\nuint32 nanosec\n"
HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
XYZ = "float64 x\nfloat64 y\nfloat64 z\n"
QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
SEP = "=" * 80 + "\n"


def msgdef(main, deps):
    return main + "".join(f"{SEP}MSG: {name}\n{body}" for name, body in deps)


DEFS = {
    "geometry_msgs/msg/PoseStamped": msgdef(
        "std_msgs/Header header\nPose pose\n",
        [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
         ("geometry_msgs/Pose", "Point position\nQuaternion orientation\n"),
         ("geometry_msgs/Point", XYZ), ("geometry_msgs/Quaternion", QUAT)]),
    "geometry_msgs/msg/PointStamped": msgdef(
        "std_msgs/Header header\nPoint point\n",
        [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
         ("geometry_msgs/Point", XYZ)]),
    "sensor_msgs/msg/JointState": msgdef(
        "std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
        "float64[] effort\n",
        [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME)]),
    "sensor_msgs/msg/Imu": msgdef(
        "std_msgs/Header header\ngeometry_msgs/Quaternion orientation\n"
        "float64[9] orientation_covariance\ngeometry_msgs/Vector3 angular_velocity\n"
        "float64[9] angular_velocity_covariance\ngeometry_msgs/Vector3 linear_acceleration\n"
        "float64[9] linear_acceleration_covariance\n",
        [("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
         ("geometry_msgs/Quaternion", QUAT), ("geometry_msgs/Vector3", XYZ)]),
    "tf2_msgs/msg/TFMessage": msgdef(
        "geometry_msgs/TransformStamped[] transforms\n",
        [("geometry_msgs/TransformStamped",
          "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"),
         ("std_msgs/Header", HEADER), ("builtin_interfaces/Time", TIME),
         ("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
         ("geometry_msgs/Vector3", XYZ), ("geometry_msgs/Quaternion", QUAT)]),
    "std_msgs/msg/String": "string data\n",
}


def ns(secs):
    return round(secs * 1e9)


def header(secs, frame):
    n = ns(secs)
    return {"stamp": {"sec": n // 1_000_000_000, "nanosec": n % 1_000_000_000},
            "frame_id": frame}


def main(model_path, csv_path, out_path):
    with open(model_path, "rb") as f:
        model = tomllib.load(f)["model"]
    observations = {o["sensor"]: o for o in model["observations"]}
    exact = bytearray()
    with open(out_path, "wb") as out:
        writer = Writer(out, compression=CompressionType.NONE)
        schemas = {name: writer.register_msgdef(name, text) for name, text in DEFS.items()}
        last = 0

        def write(topic, datatype, message, arrival, stamp, batch):
            nonlocal last
            writer.write_message(topic, schemas[datatype], message, log_time=ns(arrival),
                                 publish_time=ns(arrival))
            exact.extend(struct.pack("<ddB", arrival, stamp, 1 if batch else 0))
            last = max(last, ns(arrival))

        for line in open(csv_path):
            line = line.strip()
            if not line or line.startswith("#") or line.startswith("t_secs"):
                continue
            f = [x.strip() for x in line.split(",")]
            t, record = float(f[0]), f[1]
            if record in ("sample", "batch"):
                system, sensor, stamp = f[2], f[3], float(f[4])
                o = observations[sensor]
                v = [float(x) for x in f[5:]]
                h = header(stamp, o["from"])
                topic = f"/{system}/{sensor}"
                batch = record == "batch"
                kind = o["kind"]
                if kind == "pose":
                    pose = {"position": dict(zip("xyz", v[0:3])),
                            "orientation": dict(zip("xyzw", v[3:7]))}
                    write(topic, "geometry_msgs/msg/PoseStamped", {"header": h, "pose": pose},
                          t, stamp, batch)
                elif kind == "position":
                    write(topic, "geometry_msgs/msg/PointStamped",
                          {"header": h, "point": dict(zip("xyz", v[0:3]))}, t, stamp, batch)
                elif kind == "orientation":
                    unknown = [-1.0] + [0.0] * 8
                    write(topic, "sensor_msgs/msg/Imu", {
                        "header": h, "orientation": dict(zip("xyzw", v[0:4])),
                        "orientation_covariance": [0.0] * 9,
                        "angular_velocity": dict(zip("xyz", [0.0] * 3)),
                        "angular_velocity_covariance": unknown,
                        "linear_acceleration": dict(zip("xyz", [0.0] * 3)),
                        "linear_acceleration_covariance": unknown}, t, stamp, batch)
                else:
                    names = [sensor] if len(v) == 1 else [f"{sensor}/{i}" for i in range(len(v))]
                    write(topic, "sensor_msgs/msg/JointState", {
                        "header": h, "name": names, "position": v, "velocity": [],
                        "effort": []}, t, stamp, batch)
            elif record == "truth":
                v = [float(x) for x in f[4:11]]
                tf = {"header": header(t, f[2]), "child_frame_id": f[3],
                      "transform": {"translation": dict(zip("xyz", v[0:3])),
                                    "rotation": dict(zip("xyzw", v[3:7]))}}
                write("/truth/tf", "tf2_msgs/msg/TFMessage", {"transforms": [tf]}, t, t, False)
            else:
                write("/model/changes", "std_msgs/msg/String", {"data": ",".join(f[1:])},
                      t, t, False)
        writer._writer.add_attachment(create_time=0, log_time=last,
                                      name="scenarios/exact_times",
                                      media_type="application/octet-stream",
                                      data=bytes(exact))
        writer.finish()


if __name__ == "__main__":
    if len(sys.argv) != 4:
        sys.exit(__doc__)
    main(*sys.argv[1:])
