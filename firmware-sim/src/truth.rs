//! The truth log: one CSV row per sensor period of the true state, for plots and comparisons.

use std::io::Write;

use crate::sim::TruthRecord;

/// The header of the truth log; units in brackets, frames NED (world) and FRD (body).
pub const HEADER: &str = "time_s,x_m,y_m,z_m,vn_mps,ve_mps,vd_mps,qw,qx,qy,qz,roll_rad,pitch_rad,yaw_rad,\
p_radps,q_radps,r_radps,rotor1_radps,rotor2_radps,rotor3_radps,rotor4_radps,wind_n_mps,wind_e_mps,wind_d_mps,landed";

/// Writes truth records as CSV.
pub struct TruthLog<W: Write> {
    out: W,
}

impl<W: Write> TruthLog<W> {
    pub fn new(mut out: W) -> std::io::Result<Self> {
        writeln!(out, "{HEADER}")?;
        Ok(Self { out })
    }

    pub fn record(&mut self, r: &TruthRecord) -> std::io::Result<()> {
        let q = r.attitude.quaternion();
        let (roll, pitch, yaw) = r.attitude.euler_angles();
        writeln!(
            self.out,
            "{:.6},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            r.time_us as f64 * 1e-6,
            r.position.x,
            r.position.y,
            r.position.z,
            r.velocity.x,
            r.velocity.y,
            r.velocity.z,
            q.w,
            q.i,
            q.j,
            q.k,
            roll,
            pitch,
            yaw,
            r.body_rates.x,
            r.body_rates.y,
            r.body_rates.z,
            r.rotor_speed[0],
            r.rotor_speed[1],
            r.rotor_speed[2],
            r.rotor_speed[3],
            r.wind.x,
            r.wind.y,
            r.wind.z,
            r.landed as u8
        )
    }

    pub fn flush(&mut self) -> std::io::Result<()> {
        self.out.flush()
    }

    pub fn into_inner(self) -> W {
        self.out
    }
}
