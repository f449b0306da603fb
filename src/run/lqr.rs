//! `kestrel lqr`: the LQ-servo design of the autopilot the flags describe, as JSON.

use crate::autopilot::Autopilot;

/// Prints the design (A, B, Q, R, the discrete Ad and Bd, P and K) as one JSON line.
pub fn lqr_json(ap: &Autopilot) -> Result<(), String> {
    use crate::control::lqr::LqrDesign;
    let params = &ap.params;
    let weights = crate::control::lqr::LqrWeights::from_params(params);
    let dt = 1.0 / 250.0;
    let d = LqrDesign::new(&ap.vehicle, &weights, dt).map_err(|e| e.to_string())?;
    let m = |x: &nalgebra::DMatrix<f64>| {
        let rows: Vec<String> = (0..x.nrows())
            .map(|r| {
                format!(
                    "[{}]",
                    (0..x.ncols())
                        .map(|c| format!("{:e}", x[(r, c)]))
                        .collect::<Vec<_>>()
                        .join(",")
                )
            })
            .collect();
        format!("[{}]", rows.join(","))
    };
    let k = nalgebra::DMatrix::from_iterator(4, d.k.ncols(), d.k.iter().cloned());
    println!(
        "{{\"dt\":{dt},\"a\":{},\"b\":{},\"q\":{},\"r\":{},\"ad\":{},\"bd\":{},\"p\":{},\"k\":{}}}",
        m(&d.a),
        m(&d.b),
        m(&d.q),
        m(&d.r),
        m(&d.ad),
        m(&d.bd),
        m(&d.p),
        m(&k)
    );
    Ok(())
}
