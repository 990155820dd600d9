# Four helicopters in a line: 1 leads, 2 follows 1, 3 follows 2, 4 follows 3 (l-alpha, 5 m apart).
# At 5 s the line swings into an echelon (each 5 m behind-right of its leader); the ground-station
# command "regroup" brings it back into a trail (the simulation sends it at 20 s).
#
# Units: lengths m, times s, speeds m/s, angles deg. Frame {0}: x forward, y right, z DOWN.
format_version: 1
name: line-4

fleet:
  - {sysid: 1, name: lead, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}
  - {sysid: 3, start_m: [-10, 0, -10]}
  - {sysid: 4, start_m: [-15, 0, -10]}

topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-alpha, leaders: [2]}
  - {sysid: 4, scheme: l-alpha, leaders: [3]}

formations:
  trail:                      # alpha_deg 180: straight behind the leader (in its body frame: level, its heading)
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
      - {sysid: 3, l_m: 5, alpha_deg: 180}
      - {sysid: 4, l_m: 5, alpha_deg: 180}
  echelon:                    # alpha_deg 135: behind and to the right
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 135, z_m: 0}
      - {sysid: 3, l_m: 5, alpha_deg: 135, z_m: 0}
      - {sysid: 4, l_m: 5, alpha_deg: 135, z_m: 0}

initial_formation: trail
timeline:
  - {at_s: 5, formation: echelon, transition_s: 6}
  - {on_command: regroup, formation: trail, transition_s: 6}

path:
  velocity_mps: [1, 0, 0]

control:
  rate_hz: 100                # agents' loop rate; preset "rate" scales k so that Tc k / delta = 0.5
  gains: rate
  # lalpha_frame: body        # the default, the paper's (l, alpha, z in the leader's body frame);
                              # heading: its yaw only (README, "The l-α frame"; examples/column-9.yaml)

simulation:
  duration_s: 35
  commands: {regroup: 20}
