//! Serde for `f64` statistics that may be undefined: NaN as `null`, infinities as the
//! strings `"inf"` and `"-inf"`, so every value round-trips through JSON exactly (JSON has
//! no literal for them, and `serde_json` would write all three as `null`).

use serde::{Deserialize, Deserializer, Serializer};

#[derive(Deserialize)]
#[serde(untagged)]
enum Repr {
    Number(f64),
    Text(String),
}

fn from_repr<E: serde::de::Error>(r: Option<Repr>) -> Result<f64, E> {
    match r {
        None => Ok(f64::NAN),
        Some(Repr::Number(x)) => Ok(x),
        Some(Repr::Text(s)) => match s.as_str() {
            "inf" => Ok(f64::INFINITY),
            "-inf" => Ok(f64::NEG_INFINITY),
            "nan" | "NaN" => Ok(f64::NAN),
            other => Err(E::custom(format!("`{other}` is not a number"))),
        },
    }
}

/// Serialises one value.
pub fn serialize<S: Serializer>(x: &f64, s: S) -> Result<S::Ok, S::Error> {
    match *x {
        v if v.is_finite() => s.serialize_f64(v),
        v if v == f64::INFINITY => s.serialize_str("inf"),
        v if v == f64::NEG_INFINITY => s.serialize_str("-inf"),
        _ => s.serialize_none(),
    }
}

/// Deserialises one value.
pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
    from_repr(Option::<Repr>::deserialize(d)?)
}

/// The same for a vector of values.
pub mod vec {
    use super::*;
    use serde::ser::SerializeSeq;

    struct One(f64);
    impl serde::Serialize for One {
        fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
            super::serialize(&self.0, s)
        }
    }

    /// Serialises the values.
    pub fn serialize<S: Serializer>(xs: &[f64], s: S) -> Result<S::Ok, S::Error> {
        let mut seq = s.serialize_seq(Some(xs.len()))?;
        for &x in xs {
            seq.serialize_element(&One(x))?;
        }
        seq.end()
    }

    /// Deserialises the values.
    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f64>, D::Error> {
        Vec::<Option<Repr>>::deserialize(d)?
            .into_iter()
            .map(from_repr)
            .collect()
    }
}

#[cfg(test)]
mod tests {
    #[derive(serde::Serialize, serde::Deserialize, Debug)]
    struct S {
        #[serde(with = "super")]
        x: f64,
        #[serde(with = "super::vec")]
        v: Vec<f64>,
    }

    #[test]
    fn non_finite_values_round_trip() {
        let s = S {
            x: f64::NAN,
            v: vec![1.5, f64::INFINITY, f64::NEG_INFINITY, f64::NAN, -0.25],
        };
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(json, r#"{"x":null,"v":[1.5,"inf","-inf",null,-0.25]}"#);
        let back: S = serde_json::from_str(&json).unwrap();
        assert!(back.x.is_nan());
        assert_eq!(back.v[..3], [1.5, f64::INFINITY, f64::NEG_INFINITY]);
        assert!(back.v[3].is_nan());
        assert_eq!(back.v[4], -0.25);
        assert!(serde_json::from_str::<S>(r#"{"x":"big","v":[]}"#).is_err());
    }
}
