//! Validated identifiers. Every id ends up inside a Zenoh key expression, so an id may
//! never contain a character that changes the meaning of a key (`/`, `*`, `$`, `@`, `#`,
//! `?`) nor be empty.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// The longest id accepted. Ids are path segments of keys, not free text.
pub const MAX_ID_LEN: usize = 64;

/// Why a string is not a valid id.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum IdError {
    #[error("{what} id is empty")]
    Empty { what: &'static str },
    #[error("{what} id {value:?} is longer than {MAX_ID_LEN} bytes")]
    TooLong { what: &'static str, value: String },
    #[error(
        "{what} id {value:?} contains {bad:?}; ids may use letters, digits, '-', '_' and '.' only"
    )]
    BadChar {
        what: &'static str,
        value: String,
        bad: char,
    },
}

/// Checks one id. Only a conservative alphabet is accepted, which excludes every key
/// expression metacharacter and whitespace by construction.
pub fn validate_id(what: &'static str, value: &str) -> Result<(), IdError> {
    if value.is_empty() {
        return Err(IdError::Empty { what });
    }
    if value.len() > MAX_ID_LEN {
        return Err(IdError::TooLong {
            what,
            value: value.to_owned(),
        });
    }
    if let Some(bad) = value
        .chars()
        .find(|c| !(c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.')))
    {
        return Err(IdError::BadChar {
            what,
            value: value.to_owned(),
            bad,
        });
    }
    Ok(())
}

macro_rules! id_type {
    ($(#[$doc:meta])* $name:ident, $what:literal) => {
        $(#[$doc])*
        #[derive(Clone, PartialEq, Eq, PartialOrd, Ord, Hash)]
        pub struct $name(String);

        impl $name {
            /// Validates and wraps `value`.
            pub fn new(value: impl Into<String>) -> Result<Self, IdError> {
                let value = value.into();
                validate_id($what, &value)?;
                Ok(Self(value))
            }

            /// The id as a key segment.
            pub fn as_str(&self) -> &str {
                &self.0
            }
        }

        impl fmt::Display for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(&self.0)
            }
        }

        impl fmt::Debug for $name {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                write!(f, "{}({:?})", stringify!($name), self.0)
            }
        }

        impl FromStr for $name {
            type Err = IdError;
            fn from_str(s: &str) -> Result<Self, Self::Err> {
                Self::new(s)
            }
        }

        impl AsRef<str> for $name {
            fn as_ref(&self) -> &str {
                &self.0
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
                serializer.serialize_str(&self.0)
            }
        }

        #[cfg(feature = "schema")]
        impl schemars::JsonSchema for $name {
            fn schema_name() -> std::borrow::Cow<'static, str> {
                stringify!($name).into()
            }

            fn json_schema(_: &mut schemars::SchemaGenerator) -> schemars::Schema {
                schemars::json_schema!({
                    "type": "string",
                    "minLength": 1,
                    "maxLength": MAX_ID_LEN,
                    "pattern": "^[A-Za-z0-9._-]+$",
                    "description": concat!("A ", $what, " id: ASCII letters, digits, '-', '_' and '.'")
                })
            }
        }

        // Deserialisation validates too: an id read off the wire or out of a config file
        // is as untrusted as one typed on the command line.
        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
                let value = String::deserialize(deserializer)?;
                Self::new(value).map_err(serde::de::Error::custom)
            }
        }
    };
}

id_type!(
    /// One robot + camera workcell. Every per-task key starts with it.
    CellId, "cell"
);
id_type!(
    /// One camera of a cell.
    CameraId, "camera"
);
id_type!(
    /// One robot of a cell.
    RobotId, "robot"
);
id_type!(
    /// One trained SPN model package.
    ModelId, "model"
);
id_type!(
    /// One predictor service instance.
    PredictorId, "predictor"
);
id_type!(
    /// One running node, as named in liveliness tokens and message headers.
    NodeId, "node"
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn accepts_plain_names() {
        for ok in ["cell1", "ur5-left", "d455_0", "model.v2", "A"] {
            assert!(CellId::new(ok).is_ok(), "{ok}");
        }
    }

    #[test]
    fn rejects_key_metacharacters_and_empty() {
        assert_eq!(
            CellId::new(""),
            Err(IdError::Empty { what: "cell" })
        );
        for bad in ["a/b", "*", "a**", "$x", "@sim", "#1", "a?b", "sp ace", "tab\t", "é"] {
            assert!(
                matches!(CameraId::new(bad), Err(IdError::BadChar { .. })),
                "{bad} accepted"
            );
        }
        assert!(matches!(
            RobotId::new("x".repeat(MAX_ID_LEN + 1)),
            Err(IdError::TooLong { .. })
        ));
    }

    #[test]
    fn deserialisation_validates() {
        let bad: Result<ModelId, _> = serde_json::from_str("\"a/b\"");
        assert!(bad.is_err());
        let good: ModelId = serde_json::from_str("\"spn-1\"").unwrap();
        assert_eq!(good.as_str(), "spn-1");
    }
}
