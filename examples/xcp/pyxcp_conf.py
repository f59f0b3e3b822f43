# pyxcp configuration for the rig's virtual target (docs/xcp.md): XCP on CAN FD, the identifiers
# of dbc/rig.dbc (XCP_Cmd 0x720, XCP_Res 0x721). The interface and channel are those of the rig's
# bus: SocketCAN vcan0 by default; HIL_XCP_INTERFACE=hil_uds HIL_XCP_CHANNEL=NAME for
# `hil rig ... --bus hil_uds:NAME` (any python-can interface works: pyxcp hands it to python-can).
import os

c = get_config()  # noqa: F821 (traitlets provides it when pyxcp loads this file)

c.Transport.layer = "CAN"
# s a command waits for its answer; HIL_XCP_TIMEOUT raises it where the rig shares a loaded machine (an
# answer later than this desynchronises XCP on CAN, which has no counter: see docs/xcp.md)
c.Transport.timeout = float(os.environ.get("HIL_XCP_TIMEOUT", "2.0"))
c.Transport.Can.interface = os.environ.get("HIL_XCP_INTERFACE", "socketcan")
c.Transport.Can.channel = os.environ.get("HIL_XCP_CHANNEL", "vcan0")
c.Transport.Can.can_id_master = 0x720
c.Transport.Can.can_id_slave = 0x721
c.Transport.Can.fd = True                   # [xcp] fd = true (the default); false: classic 8-byte frames
c.Transport.Can.max_dlc_required = True    # commands padded to 8 bytes, as the A2L's MAX_DLC_REQUIRED says
c.Transport.Can.bitrate = 1000000           # the XCP channel's rates (hil a2l prints them); ignored by vcan
c.Transport.Can.data_bitrate = 8000000
c.General.disconnect_response_optional = True
# No repeats inside pyxcp: on CAN (no counter in the packets) the answer to a timed-out command can come
# late and be taken for its repeat's, leaving the master one answer behind. The example session retries
# CONNECT itself, dropping late answers first; a later command that times out fails the session
# (instead of pyxcp's default of repeating it forever).
c.General.connect_retries = 0
c.General.max_retries = 0
