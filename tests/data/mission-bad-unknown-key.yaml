# An unknown key (altitude_m): the schema rejects it, naming the key path and line.
format_version: 1
fleet:
  - {sysid: 1, start_m: [0, 0, -10], altitude_m: 10}
  - {sysid: 2, start_m: [-5, 0, -10]}
topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
formations:
  trail:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
initial_formation: trail
path: {velocity_mps: [1, 0, 0]}
