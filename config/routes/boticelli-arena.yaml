# The Boticelli acceptance route in the arena (robotd eval's default for --method boticelli): 20
# positions spread over the free area, the robot centre at least 0.36 m from every obstacle and wall
# and 0.33 m all along every leg, varied headings, in an order that keeps the legs short (16.5 m in
# all). World frame [m, deg]; the first is the world's start pose.
- {x: 0.6, y: 0.6, heading: 45}
- {x: 1.3, y: 0.5, heading: -30}
- {x: 2.1, y: 0.6, heading: 150}
- {x: 2.9, y: 0.6, heading: 60}
- {x: 3.5, y: 0.5, heading: 100}
- {x: 3.5, y: 1.3, heading: -160}
- {x: 2.7, y: 1.4, heading: 20}
- {x: 3.5, y: 2.0, heading: 80}
- {x: 3.6, y: 2.9, heading: -120}
- {x: 2.8, y: 2.95, heading: 160}
- {x: 2.5, y: 3.6, heading: -60}
- {x: 1.7, y: 3.5, heading: 10}
- {x: 1.0, y: 3.55, heading: -20}
- {x: 0.45, y: 3.4, heading: -90}
- {x: 0.5, y: 2.0, heading: 30}
- {x: 1.6, y: 2.2, heading: 150}
- {x: 2.35, y: 1.95, heading: -60}
- {x: 2.2, y: 2.8, heading: 100}
- {x: 1.0, y: 1.6, heading: -100}
- {x: 1.2, y: 1.0, heading: 60}
