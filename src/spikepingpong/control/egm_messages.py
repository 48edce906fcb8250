"""Our own definitions of ABB's EGM messages (package ``abb.egm``, proto2), built in code.

Field names, numbers, types and labels are facts from ABB's Application manual "Externally Guided
Motion" (3HAC073318-001) and ros-industrial/abb_libegm's ``egm.proto`` (EGM protocol V1.1). The
descriptors are assembled here with ``descriptor_pb2`` from the table below, so no protoc step is
needed. proto2 sends repeated doubles unpacked (one tag per value), which is what the robot
controller expects.
"""

from __future__ import annotations

from typing import Any

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

F = descriptor_pb2.FieldDescriptorProto
OPT, REQ, REP = F.LABEL_OPTIONAL, F.LABEL_REQUIRED, F.LABEL_REPEATED
DOUBLE, UINT32, UINT64, BOOL = F.TYPE_DOUBLE, F.TYPE_UINT32, F.TYPE_UINT64, F.TYPE_BOOL
ENUM, MSG = F.TYPE_ENUM, F.TYPE_MESSAGE

# (message, [(field, number, label, type, type name or None, default or None)], {enum: [(value, number)]})
_Field = tuple[str, int, int, int, str | None, str | None]
_SCHEMA: list[tuple[str, list[_Field], dict[str, list[tuple[str, int]]]]] = [
    ("EgmHeader", [("seqno", 1, OPT, UINT32, None, None), ("tm", 2, OPT, UINT32, None, None),
                   ("mtype", 3, OPT, ENUM, ".abb.egm.EgmHeader.MessageType", "MSGTYPE_UNDEFINED")],
     {"MessageType": [("MSGTYPE_UNDEFINED", 0), ("MSGTYPE_COMMAND", 1), ("MSGTYPE_DATA", 2),
                      ("MSGTYPE_CORRECTION", 3), ("MSGTYPE_PATH_CORRECTION", 4)]}),
    ("EgmCartesian", [("x", 1, REQ, DOUBLE, None, None), ("y", 2, REQ, DOUBLE, None, None),
                      ("z", 3, REQ, DOUBLE, None, None)], {}),
    ("EgmQuaternion", [("u0", 1, REQ, DOUBLE, None, None), ("u1", 2, REQ, DOUBLE, None, None),
                       ("u2", 3, REQ, DOUBLE, None, None), ("u3", 4, REQ, DOUBLE, None, None)], {}),
    ("EgmEuler", [("x", 1, REQ, DOUBLE, None, None), ("y", 2, REQ, DOUBLE, None, None),
                  ("z", 3, REQ, DOUBLE, None, None)], {}),
    ("EgmClock", [("sec", 1, REQ, UINT64, None, None), ("usec", 2, REQ, UINT64, None, None)], {}),
    ("EgmPose", [("pos", 1, OPT, MSG, ".abb.egm.EgmCartesian", None),
                 ("orient", 2, OPT, MSG, ".abb.egm.EgmQuaternion", None),
                 ("euler", 3, OPT, MSG, ".abb.egm.EgmEuler", None)], {}),
    ("EgmCartesianSpeed", [("value", 1, REP, DOUBLE, None, None)], {}),
    ("EgmJoints", [("joints", 1, REP, DOUBLE, None, None)], {}),
    ("EgmExternalJoints", [("joints", 1, REP, DOUBLE, None, None)], {}),
    ("EgmPlanned", [("joints", 1, OPT, MSG, ".abb.egm.EgmJoints", None),
                    ("cartesian", 2, OPT, MSG, ".abb.egm.EgmPose", None),
                    ("externalJoints", 3, OPT, MSG, ".abb.egm.EgmJoints", None),
                    ("time", 4, OPT, MSG, ".abb.egm.EgmClock", None)], {}),
    ("EgmSpeedRef", [("joints", 1, OPT, MSG, ".abb.egm.EgmJoints", None),
                     ("cartesians", 2, OPT, MSG, ".abb.egm.EgmCartesianSpeed", None),
                     ("externalJoints", 3, OPT, MSG, ".abb.egm.EgmJoints", None)], {}),
    ("EgmPathCorr", [("pos", 1, REQ, MSG, ".abb.egm.EgmCartesian", None), ("age", 2, REQ, UINT32, None, None)], {}),
    ("EgmFeedBack", [("joints", 1, OPT, MSG, ".abb.egm.EgmJoints", None),
                     ("cartesian", 2, OPT, MSG, ".abb.egm.EgmPose", None),
                     ("externalJoints", 3, OPT, MSG, ".abb.egm.EgmJoints", None),
                     ("time", 4, OPT, MSG, ".abb.egm.EgmClock", None)], {}),
    ("EgmMotorState", [("state", 1, REQ, ENUM, ".abb.egm.EgmMotorState.MotorStateType", None)],
     {"MotorStateType": [("MOTORS_UNDEFINED", 0), ("MOTORS_ON", 1), ("MOTORS_OFF", 2)]}),
    ("EgmMCIState", [("state", 1, REQ, ENUM, ".abb.egm.EgmMCIState.MCIStateType", "MCI_UNDEFINED")],
     {"MCIStateType": [("MCI_UNDEFINED", 0), ("MCI_ERROR", 1), ("MCI_STOPPED", 2), ("MCI_RUNNING", 3)]}),
    ("EgmRapidCtrlExecState",
     [("state", 1, REQ, ENUM, ".abb.egm.EgmRapidCtrlExecState.RapidCtrlExecStateType", "RAPID_UNDEFINED")],
     {"RapidCtrlExecStateType": [("RAPID_UNDEFINED", 0), ("RAPID_STOPPED", 1), ("RAPID_RUNNING", 2)]}),
    ("EgmTestSignals", [("signals", 1, REP, DOUBLE, None, None)], {}),
    ("EgmMeasuredForce", [("force", 1, REP, DOUBLE, None, None)], {}),
    ("EgmRobot", [("header", 1, OPT, MSG, ".abb.egm.EgmHeader", None),
                  ("feedBack", 2, OPT, MSG, ".abb.egm.EgmFeedBack", None),
                  ("planned", 3, OPT, MSG, ".abb.egm.EgmPlanned", None),
                  ("motorState", 4, OPT, MSG, ".abb.egm.EgmMotorState", None),
                  ("mciState", 5, OPT, MSG, ".abb.egm.EgmMCIState", None),
                  ("mciConvergenceMet", 6, OPT, BOOL, None, None),
                  ("testSignals", 7, OPT, MSG, ".abb.egm.EgmTestSignals", None),
                  ("rapidExecState", 8, OPT, MSG, ".abb.egm.EgmRapidCtrlExecState", None),
                  ("measuredForce", 9, OPT, MSG, ".abb.egm.EgmMeasuredForce", None),
                  ("utilizationRate", 10, OPT, DOUBLE, None, None)], {}),
    ("EgmSensor", [("header", 1, OPT, MSG, ".abb.egm.EgmHeader", None),
                   ("planned", 2, OPT, MSG, ".abb.egm.EgmPlanned", None),
                   ("speedRef", 3, OPT, MSG, ".abb.egm.EgmSpeedRef", None)], {}),
    ("EgmSensorPathCorr", [("header", 1, OPT, MSG, ".abb.egm.EgmHeader", None),
                           ("pathCorr", 2, OPT, MSG, ".abb.egm.EgmPathCorr", None)], {}),
]


def _file_descriptor() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(name="spikepingpong/abb_egm.proto", package="abb.egm", syntax="proto2")
    for name, fields, enums in _SCHEMA:
        m = fdp.message_type.add(name=name)
        for enum_name, values in enums.items():
            e = m.enum_type.add(name=enum_name)
            for value_name, number in values:
                e.value.add(name=value_name, number=number)
        for fname, number, label, ftype, type_name, default in fields:
            f = m.field.add(name=fname, number=number, label=label, type=ftype)
            if type_name:
                f.type_name = type_name
            if default:
                f.default_value = default
    return fdp


_POOL = descriptor_pool.DescriptorPool()
_POOL.Add(_file_descriptor())


def _cls(name: str) -> Any:
    return message_factory.GetMessageClass(_POOL.FindMessageTypeByName(f"abb.egm.{name}"))


EgmHeader = _cls("EgmHeader")
EgmJoints = _cls("EgmJoints")
EgmPlanned = _cls("EgmPlanned")
EgmSpeedRef = _cls("EgmSpeedRef")
EgmFeedBack = _cls("EgmFeedBack")
EgmMotorState = _cls("EgmMotorState")
EgmMCIState = _cls("EgmMCIState")
EgmRapidCtrlExecState = _cls("EgmRapidCtrlExecState")
EgmRobot = _cls("EgmRobot")
EgmSensor = _cls("EgmSensor")

MSGTYPE_DATA = 2
MSGTYPE_CORRECTION = 3
MOTORS_ON, MOTORS_OFF = 1, 2
MCI_ERROR, MCI_STOPPED, MCI_RUNNING = 1, 2, 3
RAPID_STOPPED, RAPID_RUNNING = 1, 2

__all__ = ["EgmFeedBack", "EgmHeader", "EgmJoints", "EgmMCIState", "EgmMotorState", "EgmPlanned",
           "EgmRapidCtrlExecState", "EgmRobot", "EgmSensor", "EgmSpeedRef"]
