# The depth-from-focus paper's run (Pacheco et al.): the robot starts at (0, 0) heading north (90 deg) and
# drives to (0, 4.6 m) along a ~2 m wide corridor with a nearly homogeneous noise-textured floor. The first
# obstacle stands in the middle of the corridor (the robot turns left round it), then one on the left by the
# wall and one on the right; the paper's frame poses (its Table 1) are all at least 0.3 m clear of them,
# and the straight legs between them pass outside the sonar veto's corridor (radius + 5 cm), so the
# Pioneer drives the paper's route as it is.
version: 1
name: corridor
floor:
  texture: {pattern: noise, colour: [122, 120, 116], contrast: 0.12, scale: 0.015, seed: 3}
brightness: 0.8
walls:
  - points: [[-1.0, -1.0], [1.0, -1.0], [1.0, 6.5], [-1.0, 6.5], [-1.0, -1.0]]
    thickness: 0.12
    height: 2.6
    texture: {pattern: plain, colour: [210, 205, 195]}
solids:
  - name: obstacle_middle
    polygon: [[0.2, 0.95], [0.7, 0.95], [0.7, 1.35], [0.2, 1.35]]
    height: 0.45
    texture: {pattern: plain, colour: [60, 45, 40]}
  - name: obstacle_left
    polygon: [[-0.94, 2.0], [-0.65, 2.0], [-0.65, 2.5], [-0.94, 2.5]]
    height: 0.7
    texture: {pattern: stripes, colour: [40, 60, 120], colour2: [200, 200, 210], scale: 0.08, direction: vertical}
  - name: obstacle_right
    polygon: [[0.5, 3.3], [0.94, 3.3], [0.94, 3.7], [0.5, 3.7]]
    height: 0.5
    texture: {pattern: checker, colour: [170, 60, 50], colour2: [225, 220, 210], scale: 0.1}
goal:
  position: [0.0, 5.6]
start: {x: 0.0, y: 0.0, heading: 90}
