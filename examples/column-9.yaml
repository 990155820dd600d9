# Nine helicopters in one l-alpha column (each 5 m behind the one ahead) that swings into a 135° echelon
# over 6 s at 3 s and back into the trail on the ground-station command "regroup" (simulated at 15 s).
#
# The l-alpha links measure l, alpha and z in the leader's *heading* frame (control.lalpha_frame: heading):
# a leader's pitch and roll do not tilt its follower's slot. With the paper's body frame (delete the key,
# or write body) the same swing loses helicopter 9 in SITL, and `heliform mission check` says so
# (rule transition pace); README, "The l-α frame".
#
# Units: lengths m, times s, speeds m/s, angles deg. Frame {0}: x forward, y right, z DOWN.
format_version: 1
name: column-9

fleet:
  - {sysid: 1, name: lead, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}
  - {sysid: 3, start_m: [-10, 0, -10]}
  - {sysid: 4, start_m: [-15, 0, -10]}
  - {sysid: 5, start_m: [-20, 0, -10]}
  - {sysid: 6, start_m: [-25, 0, -10]}
  - {sysid: 7, start_m: [-30, 0, -10]}
  - {sysid: 8, start_m: [-35, 0, -10]}
  - {sysid: 9, start_m: [-40, 0, -10]}

topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-alpha, leaders: [2]}
  - {sysid: 4, scheme: l-alpha, leaders: [3]}
  - {sysid: 5, scheme: l-alpha, leaders: [4]}
  - {sysid: 6, scheme: l-alpha, leaders: [5]}
  - {sysid: 7, scheme: l-alpha, leaders: [6]}
  - {sysid: 8, scheme: l-alpha, leaders: [7]}
  - {sysid: 9, scheme: l-alpha, leaders: [8]}

formations:
  trail:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
      - {sysid: 3, l_m: 5, alpha_deg: 180}
      - {sysid: 4, l_m: 5, alpha_deg: 180}
      - {sysid: 5, l_m: 5, alpha_deg: 180}
      - {sysid: 6, l_m: 5, alpha_deg: 180}
      - {sysid: 7, l_m: 5, alpha_deg: 180}
      - {sysid: 8, l_m: 5, alpha_deg: 180}
      - {sysid: 9, l_m: 5, alpha_deg: 180}
  echelon:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 135}
      - {sysid: 3, l_m: 5, alpha_deg: 135}
      - {sysid: 4, l_m: 5, alpha_deg: 135}
      - {sysid: 5, l_m: 5, alpha_deg: 135}
      - {sysid: 6, l_m: 5, alpha_deg: 135}
      - {sysid: 7, l_m: 5, alpha_deg: 135}
      - {sysid: 8, l_m: 5, alpha_deg: 135}
      - {sysid: 9, l_m: 5, alpha_deg: 135}

initial_formation: trail
timeline:
  - {at_s: 3, formation: echelon, transition_s: 6}
  - {on_command: regroup, formation: trail, transition_s: 6}

path:
  velocity_mps: [1, 0, 0]

control:
  rate_hz: 100
  gains: rate
  lalpha_frame: heading

simulation:
  duration_s: 30
  commands: {regroup: 15}
