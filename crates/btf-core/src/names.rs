//! The names of settings' values: one table per enum (its `ALL` and `name`), from which
//! [`named!`](crate::named) derives parsing (`FromStr`, with a message that lists every
//! name), `Display` and serde, so that a flag, a config field and a message all read the
//! same table and no name is written twice.

/// Implements `FromStr`, `Display`, `Serialize` and `Deserialize` for an enum with an
/// inherent `ALL` array and `fn name(self) -> &'static str`. An unknown name is refused with
/// "'NAME', expected one of A, B, C".
#[macro_export]
macro_rules! named {
    ($t:ty) => {
        impl ::std::str::FromStr for $t {
            type Err = String;
            fn from_str(text: &str) -> Result<Self, String> {
                <$t>::ALL
                    .into_iter()
                    .find(|v| v.name() == text)
                    .ok_or_else(|| {
                        let all: Vec<&str> = <$t>::ALL.iter().map(|v| v.name()).collect();
                        format!("'{text}', expected one of {}", all.join(", "))
                    })
            }
        }
        impl ::std::fmt::Display for $t {
            fn fmt(&self, f: &mut ::std::fmt::Formatter<'_>) -> ::std::fmt::Result {
                f.write_str(self.name())
            }
        }
        impl $crate::names::serde::Serialize for $t {
            fn serialize<S: $crate::names::serde::Serializer>(
                &self,
                s: S,
            ) -> Result<S::Ok, S::Error> {
                s.serialize_str(self.name())
            }
        }
        impl<'de> $crate::names::serde::Deserialize<'de> for $t {
            fn deserialize<D: $crate::names::serde::Deserializer<'de>>(
                d: D,
            ) -> Result<Self, D::Error> {
                let text = <String as $crate::names::serde::Deserialize>::deserialize(d)?;
                text.parse()
                    .map_err(<D::Error as $crate::names::serde::de::Error>::custom)
            }
        }
    };
}

#[doc(hidden)]
pub use serde;

/// A setting that is on or off (`on`, `off`), as configs and flags write it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Switch {
    /// `on`.
    On,
    /// `off`.
    Off,
}

impl Switch {
    /// Every value.
    pub const ALL: [Self; 2] = [Self::On, Self::Off];

    /// The name in configs and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Self::On => "on",
            Self::Off => "off",
        }
    }

    /// Whether it is on.
    pub fn is_on(self) -> bool {
        self == Self::On
    }
}

impl From<bool> for Switch {
    fn from(on: bool) -> Self {
        if on { Self::On } else { Self::Off }
    }
}

crate::named!(Switch);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_parse_print_and_list_the_others_when_unknown() {
        assert_eq!("off".parse::<Switch>(), Ok(Switch::Off));
        assert_eq!(Switch::On.to_string(), "on");
        assert_eq!(
            "yes".parse::<Switch>(),
            Err("'yes', expected one of on, off".to_string())
        );
        let t: toml::Table = toml::from_str("s = \"on\"").unwrap();
        let s: Switch = t["s"].clone().try_into().unwrap();
        assert_eq!(s, Switch::On);
        assert_eq!(
            toml::Value::try_from(Switch::Off).unwrap().as_str(),
            Some("off")
        );
    }
}
