"""Training mode (issue 19): a simulated machine and docking that a trainee drives from the page.

``machine``: levers in, joint angles, base pose and lock travel out (hydraulic speeds and ramps,
hard stops at the joint ranges and cylinder strokes, skid-steer tracks; assets/training.toml
[machine]). ``docking``: the quick-hitch taking the attachment (engagement, the lift about the
support point, the lock, collisions; [docking]). Both are pure models: the live loop steps them
at the link's rate, machine first, then docking, and turns their states into the robot's sensor
stream and camera.
"""
