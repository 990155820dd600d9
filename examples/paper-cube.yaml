# The paper's Sec. 5.3 mission: eight helicopters in the Fig. 16 topology change from a planar 5 m grid
# to a 5 m cube at t = 0 (8 s transition) while the virtual leader flies a straight line at 1 m/s.
#
# Units: lengths m, times s, speeds m/s, angles deg. Frame {0}: x forward, y right, z DOWN
# (z = -10 is 10 m above the origin). Helicopters are MAVLink sysids.
format_version: 1
name: paper-cube

fleet:                        # start_m: centre of mass at mission start; psi_deg: start yaw
  - {sysid: 1, name: heli-1, start_m: [0, 0, -10]}
  - {sysid: 2, name: heli-2, start_m: [0, 5, -10]}
  - {sysid: 3, name: heli-3, start_m: [-5, 5, -10]}
  - {sysid: 4, name: heli-4, start_m: [-5, 0, -10]}
  - {sysid: 5, name: heli-5, start_m: [-10, 0, -10]}
  - {sysid: 6, name: heli-6, start_m: [-10, 5, -10]}
  - {sysid: 7, name: heli-7, start_m: [5, 0, -10]}
  - {sysid: 8, name: heli-8, start_m: [5, 5, -10]}

topology:                     # Fig. 16; every formation of the mission shares it
  - {sysid: 1, scheme: leader}
  - {sysid: 2, scheme: l-alpha, leaders: [1]}
  - {sysid: 3, scheme: l-l, leaders: [2, 1]}
  - {sysid: 4, scheme: l-l, leaders: [3, 1]}
  - {sysid: 5, scheme: l-alpha, leaders: [1]}
  - {sysid: 6, scheme: l-alpha, leaders: [2]}
  - {sysid: 7, scheme: l-alpha, leaders: [4]}
  - {sysid: 8, scheme: l-alpha, leaders: [3]}

formations:
  grid:                       # planar 5 m grid, two columns of four
    slots:
      - {sysid: 1}                                  # leader: offset_m [0, 0, 0] from the virtual leader
      - {sysid: 2, l_m: 5, alpha_deg: 90, z_m: 0}   # 5 m to the right of 1
      - {sysid: 3, l1_m: 5, l2_m: 7.07107, beta_deg: 90}
      - {sysid: 4, l1_m: 5, l2_m: 5, beta_deg: 90}
      - {sysid: 5, l_m: 10, alpha_deg: 180, z_m: 0}
      - {sysid: 6, l_m: 10, alpha_deg: 180, z_m: 0}
      - {sysid: 7, l_m: 10, alpha_deg: 0, z_m: 0}
      - {sysid: 8, l_m: 10, alpha_deg: 0, z_m: 0}
  cube:                       # 5-8 rise 5 m above 4, 3, 1, 2
    slots:
      - {sysid: 1}
      - {sysid: 2, l_m: 5, alpha_deg: 90, z_m: 0}
      - {sysid: 3, l1_m: 5, l2_m: 7.07107, beta_deg: 90}
      - {sysid: 4, l1_m: 5, l2_m: 5, beta_deg: 90}
      - {sysid: 5, l_m: 5, alpha_deg: 180, z_m: -5}
      - {sysid: 6, l_m: 5, alpha_deg: 180, z_m: -5}
      - {sysid: 7, l_m: 5, alpha_deg: 0, z_m: -5}
      - {sysid: 8, l_m: 5, alpha_deg: 0, z_m: -5}

initial_formation: grid
timeline:
  - {at_s: 0, formation: cube, transition_s: 8}

path:                         # virtual leader; start_m omitted: it starts at helicopter 1's control point
  velocity_mps: [1, 0, 0]
  psi_deg: 0

control:                      # what onboard agents run: 100 Hz, k scaled so that Tc k / delta = 0.5
  rate_hz: 100                # (the paper's k = 100, delta = 0.1 m / pi/40 rad need >= 637 Hz: see
  gains: rate                 #  `heliform sim cube`, which reproduces the paper at 1 kHz in-process)
  # lalpha_frame: body        # the default, the paper's (l, alpha, z in the leader's body frame);
                              # heading: its yaw only (README, "The l-α frame"; examples/column-9.yaml)

min_separation_m: 2.5

simulation:                   # conditions of a simulated run only; never uploaded
  duration_s: 35
  wind:                       # lateral wind rising to 10 m/s (along -y) at 17.5 s and back to 0 at 35 s
    - {t_s: 0, velocity_mps: [0, 0, 0]}
    - {t_s: 17.5, velocity_mps: [0, -10, 0]}
    - {t_s: 35, velocity_mps: [0, 0, 0]}
  mass_scale: 1.0             # plant mass/inertia scale (e.g. 1.2: 20 % heavier than the controllers think)
