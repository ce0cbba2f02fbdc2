# gimbal-ctl daemon configuration (gimbal-ctl serve --config FILE). Every key is optional; the values
# shown are the defaults. Units: angles rad, rates rad/s, times s, frequencies Hz.
# Install as /etc/gimbal-ctl/gimbal-ctl.yaml for the systemd unit.

bus:                      # any python-can interface: can.Bus(interface, channel, bitrate, **options)
  interface: socketcand   # socketcan for vcan0/can0 on Linux; socketcand for the loopback emulator
  channel: vcan0
  # bitrate: 1000000      # only for interfaces that set it (socketcan leaves it to systemd-networkd)
  options:                # extra keyword arguments of the interface (socketcand: host, port)
    host: 127.0.0.1
    port: 29536

axes:                     # node ids and calibration: lambda_i = sign * (encoder - offset)
  pitch: {node: 1, sign: 1, offset: 0.0}
  roll:  {node: 2, sign: 1, offset: 0.0}
  yaw:   {node: 3, sign: 1, offset: 0.0}

loop:
  rate_hz: 500            # 1..1000
  spin_us: 250            # busy-wait before each deadline while enabled (sharper timing, costs CPU)
  realtime_priority: 0    # 1..99: SCHED_FIFO for the loop thread (needs CAP_SYS_NICE / LimitRTPRIO=)

controller:               # the synergistic hybrid tracker (gimbal_ctl.control)
  law: saturated          # saturated | gradient (the second-order law needs torque, not rate, input)
  atlas: cayley           # cayley | log
  # kx: 1.0               # gains default to gimbal_ctl.control.defaults.recommended_gains
  # delta: 1.0            # hysteresis of the chart switch
  # bound: 1.0            # saturation bound b of the saturated law

limits:
  motor_rate: 6.0         # |joint rate| cap per axis (<= 16.38, the wire range); sent to the axes at enable,
  motor_accel: 200.0      # with this acceleration limit (rad/s^2) and
  device_watchdog: 0.1    # the axes' own watchdog: no valid command for this long and they stop and latch
  joint_range:            # [low, high] of lambda_i, null = continuous; motion beyond is not commanded
    pitch: [-1.5, 1.5]
    roll: [-0.7, 0.7]
    yaw: null
  min_cos: 0.05           # gimbal lock: below this |cos roll| the rate map is regularised (reported)
  stall_rate: 0.05        # an axis commanded faster than this ...
  stall_time: 0.3         # ... whose encoder does not change for this long is stalled (fault)

timeouts:
  feedback: 0.05          # max age of an axis's last valid feedback frame
  heartbeat: 0.5          # max age of its last valid heartbeat
  enable: 1.0             # every axis must report ENABLED this soon after enable
  bus_silence: 0.5        # no frame at all for this long: the transport is dead, reconnect
  reconnect_initial: 0.1  # reconnect backoff: first wait ...
  reconnect_max: 2.0      # ... doubling up to this

control:
  socket: /run/gimbal-ctl/control.sock   # in the unit's RuntimeDirectory
  group: gimbal           # socket mode 0660, owned by this group; members may command the gimbal
  max_request_bytes: 262144
