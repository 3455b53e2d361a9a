"""Force-interactive hand-arm teleoperation (paper, "Force-Interactive Hand-Arm Teleoperation").

    retarget   human hand landmarks -> LEAP joint targets (vector retargeting, the paper's cost)
    wrist      tracked wrist pose -> EE target (calibration, clutch, scaling, workspace, speed limits)
    haptics    wrist force -> vibration intensity -> framed serial protocol to the STM32F103
    devices    keyboard, SpaceMouse, replay, RealSense T265, Leap Motion; grasp presets
    session    the device-agnostic loop core (no simulator import)

See docs/teleop.md. Importing this package loads neither MuJoCo nor pytorch-kinematics; the retargeter
does when constructed.
"""

from admitdiff.teleop.devices import (BUTTON_CALIBRATE, BUTTON_CLUTCH, BUTTON_QUIT, GRASP_PRESETS,
                                      DeviceReading, DeviceUnavailable, KeyboardDevice, ReplayDevice,
                                      StreamWriter, TeleopDevice, grasp_preset, open_device)
from admitdiff.teleop.haptics import (ForceFeedbackConfig, ForceToIntensity, HapticsConfig, HapticsSender,
                                      encode_frame)
from admitdiff.teleop.retarget import (DEFAULT_VECTORS, FINGERTIP_OFFSETS, LeapHandKinematics, RetargetConfig,
                                       VectorRetargeter)
from admitdiff.teleop.session import TeleopCommand, TeleopConfig, TeleopSession
from admitdiff.teleop.wrist import WristMapConfig, WristMapper, WristTarget

__all__ = [
    "BUTTON_CALIBRATE", "BUTTON_CLUTCH", "BUTTON_QUIT", "GRASP_PRESETS", "DeviceReading", "DeviceUnavailable",
    "KeyboardDevice", "ReplayDevice", "StreamWriter", "TeleopDevice", "grasp_preset", "open_device",
    "ForceFeedbackConfig", "ForceToIntensity", "HapticsConfig", "HapticsSender", "encode_frame",
    "DEFAULT_VECTORS", "FINGERTIP_OFFSETS", "LeapHandKinematics", "RetargetConfig", "VectorRetargeter",
    "TeleopCommand", "TeleopConfig", "TeleopSession", "WristMapConfig", "WristMapper", "WristTarget",
]
