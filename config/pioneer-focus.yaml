# Simulated Pioneer with the focus paper's camera geometry (Pacheco et al.): H = 109 cm,
# tilt 32 deg from the vertical, fields of view 48 x 37 deg. `robotd eval --method focus` uses it.
robot: {name: p2dx-focus, state_dir: ./state/p2dx-focus, radius: 0.26}
base: {kind: arcos, port: "sim://pioneer", baud: 9600, max_v: 0.4, max_omega_deg: 50}
camera:
  source: sim
  width: 640
  height: 480
  hfov_deg: 48
  vfov_deg: 37
  # The paper's 32 deg tilt is measured from the vertical (its eq. 2 and the floor it sees, 0.26 to
  # 1.3 m ahead, need that): the optical axis is 58 deg below the horizon.
  mount: {x: 0.0, y: 0.0, z: 1.09, tilt0_deg: -58}
mapping: {methods: [focus]}
zenoh: {listen: ["tcp/127.0.0.1:7447"]}
sim:
  world: config/worlds/corridor.yaml
  # A well-calibrated differential drive over the paper's 4.6 m run; the edge profile keeps the
  # harsher 1 % / 0.5 deg per m of its issue. The local grid is integrated with odometry alone.
  odometry_noise: {distance_frac: 0.003, heading_deg_per_m: 0.2}
