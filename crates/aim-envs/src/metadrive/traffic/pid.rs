//! The PID controller of traffic's lane keeping (heading and lateral).

/// A PID controller as upstream's `PIDController`: the result is
/// `-(k_p e + k_i sum(e) + k_d (e - e_prev))`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pid {
    /// Proportional gain.
    pub k_p: f64,
    /// Integral gain.
    pub k_i: f64,
    /// Derivative gain.
    pub k_d: f64,
    p_error: f64,
    i_error: f64,
    d_error: f64,
}

impl Pid {
    /// A controller with zero state.
    pub const fn new(k_p: f64, k_i: f64, k_d: f64) -> Pid {
        Pid {
            k_p,
            k_i,
            k_d,
            p_error: 0.0,
            i_error: 0.0,
            d_error: 0.0,
        }
    }

    /// Feeds `error` and returns the control.
    pub fn update(&mut self, error: f64) -> f64 {
        self.i_error += error;
        self.d_error = error - self.p_error;
        self.p_error = error;
        -self.k_p * self.p_error - self.k_i * self.i_error - self.k_d * self.d_error
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pid_matches_upstream_sign_convention() {
        let mut p = Pid::new(1.0, 0.5, 2.0);
        // error 1: -(1 + 0.5 + 2) ; error 1 again: -(1 + 1 + 0).
        assert_eq!(p.update(1.0), -3.5);
        assert_eq!(p.update(1.0), -2.0);
    }
}
