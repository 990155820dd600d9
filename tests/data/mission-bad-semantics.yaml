# Schema-valid, but: paper gains at 100 Hz, a timeline target that does not exist, "spare" unreachable.
format_version: 1
fleet:
  - {sysid: 1, start_m: [0, 0, -10]}
  - {sysid: 2, start_m: [-5, 0, -10]}
topology:
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
formations:
  trail:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 180}
  spare:
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 8, alpha_deg: 180}
initial_formation: trail
timeline:
  - {at_s: 3, formation: wedge, transition_s: 2}
path: {velocity_mps: [1, 0, 0]}
control: {rate_hz: 100, gains: paper}
