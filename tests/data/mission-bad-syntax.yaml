format_version: 1
fleet:
  - {sysid: 1, start_m: [0, 0, -10]
  - {sysid: 2, start_m: [-5, 0, -10]}
