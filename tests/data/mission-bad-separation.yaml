# Helicopter 3's slot in "close" is 1 m from helicopter 2's.
format_version: 1
fleet:
  - {sysid: 1, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}
  - {sysid: 3, start_m: [-10, 0, -10]}
topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-alpha, leaders: [1]}
formations:
  close:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
      - {sysid: 3, l_m: 6, alpha_deg: 180}
initial_formation: close
path: {velocity_mps: [1, 0, 0]}
