//! The simulated robot: a Cartesian end-effector and a gripper, each a first-order lag.

use actionmap_controller::AXES;

/// First-order plant: `x' = (setpoint - x) / tau`, integrated exactly per tick.
#[derive(Debug, Clone)]
pub struct Plant {
    /// End-effector pose, `x y z roll pitch yaw`.
    pub pose: [f32; AXES],
    /// Gripper opening command tracked, in the head's open / close units.
    pub gripper: f32,
    alpha: f32,
    alpha_grip: f32,
}

impl Plant {
    /// A plant at `pose`, with time constants `tau` (pose) and `tau_grip` (gripper) in seconds.
    pub fn new(pose: [f32; AXES], gripper: f32, tau: f32, tau_grip: f32, tick_hz: f32) -> Plant {
        let dt = 1.0 / tick_hz;
        Plant {
            pose,
            gripper,
            alpha: 1.0 - (-dt / tau).exp(),
            alpha_grip: 1.0 - (-dt / tau_grip).exp(),
        }
    }

    /// One tick toward the setpoint.
    pub fn step(&mut self, setpoint: &[f32; AXES], gripper: f32) {
        for (x, s) in self.pose.iter_mut().zip(setpoint) {
            *x += self.alpha * (s - *x);
        }
        self.gripper += self.alpha_grip * (gripper - self.gripper);
    }
}
