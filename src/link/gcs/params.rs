//! The parameter protocol's pure parts: PX4's bytewise INT32 encoding, names, PARAM_VALUE, the
//! checks of a PARAM_SET before the control loop applies it, and the changes PREFLIGHT_STORAGE
//! asks for.

use mavlink::dialects::common::*;

use crate::params::{ParamError, ParamType, Params};

/// PX4 sends INT32 parameters bytewise in the float field.
pub fn encode_param(kind: ParamType, value: f32) -> f32 {
    match kind {
        ParamType::Float => value,
        ParamType::Int => f32::from_bits(value as i32 as u32),
    }
}

/// Reads a PARAM_SET value: floats as they are; integers bytewise (PX4, QGC, MAVSDK) or, when the
/// float is itself a whole number, as a cast (pymavlink scripts).
pub fn decode_param(kind: ParamType, raw: f32) -> f32 {
    match kind {
        ParamType::Float => raw,
        ParamType::Int => {
            if raw.is_finite() && raw.fract() == 0.0 && raw.abs() < 16_777_216.0 && raw != 0.0 {
                raw
            } else {
                raw.to_bits() as i32 as f32
            }
        }
    }
}

pub fn param_id(name: &str) -> [u8; 16] {
    let mut id = [0u8; 16];
    for (d, s) in id.iter_mut().zip(name.bytes()) {
        *d = s;
    }
    id
}

pub fn param_name(id: &[u8; 16]) -> String {
    let end = id.iter().position(|&b| b == 0).unwrap_or(16);
    String::from_utf8_lossy(&id[..end]).into_owned()
}

/// PARAM_VALUE of parameter `index` as `params` hold it.
pub fn param_value(params: &Params, index: usize) -> Option<MavMessage> {
    let def = Params::def(index)?;
    let value = params.get_index(index)?;
    Some(MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
        param_value: encode_param(def.kind, value),
        param_count: Params::count() as u16,
        param_index: index as u16,
        param_id: param_id(def.name).into(),
        param_type: match def.kind {
            ParamType::Float => MavParamType::MAV_PARAM_TYPE_REAL32,
            ParamType::Int => MavParamType::MAV_PARAM_TYPE_INT32,
        },
    }))
}

/// Why a PARAM_SET was refused on the link.
#[derive(Debug, PartialEq)]
pub enum SetRefused {
    /// No such name (the name as sent, control characters and all).
    Unknown(String),
    /// Known, but the type or value is refused: say why, answer with the value kept.
    Refused { index: usize, why: String },
}

/// Checks a PARAM_SET against the table (name, type, value): Ok((index, name, value)) to apply.
pub fn check_set(params: &Params, p: &PARAM_SET_DATA) -> Result<(usize, String, f32), SetRefused> {
    let name = param_name(&p.param_id);
    let Some(index) = Params::index_of(&name) else {
        return Err(SetRefused::Unknown(name));
    };
    let def = Params::def(index).expect("index from the table");
    let type_ok = matches!(
        (def.kind, p.param_type),
        (ParamType::Float, MavParamType::MAV_PARAM_TYPE_REAL32)
            | (ParamType::Int, MavParamType::MAV_PARAM_TYPE_INT32)
    );
    if !type_ok {
        let why = ParamError::Rejected(format!("{name}: wrong type {:?}", p.param_type));
        return Err(SetRefused::Refused {
            index,
            why: why.to_string(),
        });
    }
    let value = decode_param(def.kind, p.param_value);
    let mut trial = params.clone();
    match trial.set(&name, value) {
        Ok(_) => Ok((index, name, value)),
        Err(e) => Err(SetRefused::Refused {
            index,
            why: e.to_string(),
        }),
    }
}

/// The (name, value) changes that turn `now` into `target`, in table order.
pub fn changes(now: &Params, target: &Params) -> Vec<(String, f32)> {
    (0..Params::count())
        .filter_map(|i| {
            let def = Params::def(i)?;
            let (a, b) = (now.get_index(i)?, target.get_index(i)?);
            // the command line's signing state: no file or reset changes it
            (a != b && def.name != "MAV_SIGN_CFG").then(|| (def.name.to_string(), b))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn int_params_travel_bytewise_and_casts_are_understood() {
        assert_eq!(encode_param(ParamType::Int, 1.0).to_bits(), 1);
        assert_eq!(decode_param(ParamType::Int, f32::from_bits(1)), 1.0);
        assert_eq!(decode_param(ParamType::Int, 1.0), 1.0);
        assert_eq!(decode_param(ParamType::Int, 0.0), 0.0);
        assert_eq!(decode_param(ParamType::Float, 2.5), 2.5);
    }

    #[test]
    fn a_set_is_checked_by_name_type_and_range() {
        let params = Params::default();
        let set = |name: &str, value: f32, t| PARAM_SET_DATA {
            param_value: value,
            target_system: 1,
            target_component: 1,
            param_id: param_id(name).into(),
            param_type: t,
        };
        let real = MavParamType::MAV_PARAM_TYPE_REAL32;
        assert!(check_set(&params, &set("MPC_XY_P", 1.5, real)).is_ok());
        assert!(matches!(
            check_set(&params, &set("NO_SUCH", 1.0, real)),
            Err(SetRefused::Unknown(n)) if n == "NO_SUCH"
        ));
        assert!(matches!(
            check_set(
                &params,
                &set("MPC_XY_P", 1.5, MavParamType::MAV_PARAM_TYPE_INT32)
            ),
            Err(SetRefused::Refused { .. })
        ));
        assert!(matches!(
            check_set(&params, &set("MPC_XY_P", f32::NAN, real)),
            Err(SetRefused::Refused { .. })
        ));
    }

    #[test]
    fn changes_list_what_differs() {
        let a = Params::default();
        let mut b = a.clone();
        b.set("MPC_XY_P", 1.5).unwrap();
        assert_eq!(changes(&a, &b), vec![("MPC_XY_P".to_string(), 1.5)]);
        assert!(changes(&a, &a).is_empty());
    }
}
