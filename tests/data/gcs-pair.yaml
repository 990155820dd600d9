# Two helicopters for the ground-station tests: 1 leads, 2 follows 5 m behind (l-alpha), then echelon.
format_version: 1
name: gcs-pair

fleet:
  - {sysid: 1, name: lead, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}

topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}

formations:
  trail:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
  echelon:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 135, z_m: 0}

initial_formation: trail
timeline:
  - {on_command: regroup, formation: echelon, transition_s: 4}

path:
  velocity_mps: [1, 0, 0]

control:
  rate_hz: 100
  gains: rate

simulation:
  duration_s: 30
