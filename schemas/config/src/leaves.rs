//! The numbers, strings and lists of a serializable configuration, each with its dotted key
//! (`control.lqr_q[1]`, `sim.obstacles[0].at_m`): what the range check walks, so that no
//! key of the model can escape it. A serializer rather than a TOML table because a
//! `u64` above `i64::MAX` (a seed given on the command line) is not representable in TOML.

use serde::Serialize;
use serde::ser::{self, Impossible};

/// One numeric value of the configuration.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Number {
    /// Any Rust integer type.
    Int(i128),
    /// `f32` or `f64`.
    Float(f64),
}

/// One value of the configuration the bounds check looks at.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Leaf {
    /// A number.
    Num(Number),
    /// A string (or path) of this many bytes.
    Str(usize),
    /// A list of variable length (a `Vec`) with this many entries; fixed-size arrays are
    /// not lists.
    List(usize),
}

/// Every number, string and list of `value` with its dotted key, in declaration order.
pub(crate) fn leaves<T: Serialize>(value: &T) -> Result<Vec<(String, Leaf)>, String> {
    let mut leaves = Leaves::default();
    value.serialize(&mut leaves).map_err(|e| e.0)?;
    Ok(leaves.out)
}

#[derive(Default)]
struct Leaves {
    path: String,
    out: Vec<(String, Leaf)>,
}

#[derive(Debug)]
struct Error(String);

impl std::fmt::Display for Error {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Error {}

impl ser::Error for Error {
    fn custom<M: std::fmt::Display>(msg: M) -> Self {
        Error(msg.to_string())
    }
}

impl Leaves {
    fn push(&mut self, leaf: Leaf) -> Result<(), Error> {
        self.out.push((self.path.clone(), leaf));
        Ok(())
    }

    fn int(&mut self, v: i128) -> Result<(), Error> {
        self.push(Leaf::Num(Number::Int(v)))
    }

    fn float(&mut self, v: f64) -> Result<(), Error> {
        self.push(Leaf::Num(Number::Float(v)))
    }

    /// Serializes `value` under `path`, restoring the current path afterwards.
    fn child<T: Serialize + ?Sized>(&mut self, path: String, value: &T) -> Result<(), Error> {
        let saved = std::mem::replace(&mut self.path, path);
        let r = value.serialize(&mut *self);
        self.path = saved;
        r
    }
}

/// A struct, sequence or tuple being walked.
struct Compound<'a> {
    leaves: &'a mut Leaves,
    base: String,
    index: usize,
}

impl Compound<'_> {
    fn element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        let path = format!("{}[{}]", self.base, self.index);
        self.index += 1;
        self.leaves.child(path, value)
    }

    fn field<T: Serialize + ?Sized>(&mut self, key: &str, value: &T) -> Result<(), Error> {
        let path = if self.base.is_empty() {
            key.to_owned()
        } else {
            format!("{}.{key}", self.base)
        };
        self.leaves.child(path, value)
    }
}

impl<'a> ser::Serializer for &'a mut Leaves {
    type Ok = ();
    type Error = Error;
    type SerializeSeq = Compound<'a>;
    type SerializeTuple = Compound<'a>;
    type SerializeTupleStruct = Compound<'a>;
    type SerializeTupleVariant = Compound<'a>;
    type SerializeMap = Impossible<(), Error>;
    type SerializeStruct = Compound<'a>;
    type SerializeStructVariant = Compound<'a>;

    fn serialize_bool(self, _: bool) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_i8(self, v: i8) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_i16(self, v: i16) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_i32(self, v: i32) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_i64(self, v: i64) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_i128(self, v: i128) -> Result<(), Error> {
        self.int(v)
    }
    fn serialize_u8(self, v: u8) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_u16(self, v: u16) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_u32(self, v: u32) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_u64(self, v: u64) -> Result<(), Error> {
        self.int(v.into())
    }
    fn serialize_u128(self, v: u128) -> Result<(), Error> {
        self.int(i128::try_from(v).unwrap_or(i128::MAX))
    }
    fn serialize_f32(self, v: f32) -> Result<(), Error> {
        self.float(v.into())
    }
    fn serialize_f64(self, v: f64) -> Result<(), Error> {
        self.float(v)
    }
    fn serialize_char(self, _: char) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_str(self, v: &str) -> Result<(), Error> {
        self.push(Leaf::Str(v.len()))
    }
    fn serialize_bytes(self, _: &[u8]) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_none(self) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_some<T: Serialize + ?Sized>(self, value: &T) -> Result<(), Error> {
        value.serialize(self)
    }
    fn serialize_unit(self) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_unit_struct(self, _: &'static str) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_unit_variant(self, _: &'static str, _: u32, _: &'static str) -> Result<(), Error> {
        Ok(())
    }
    fn serialize_newtype_struct<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        value.serialize(self)
    }
    fn serialize_newtype_variant<T: Serialize + ?Sized>(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        value.serialize(self)
    }
    fn serialize_seq(self, len: Option<usize>) -> Result<Compound<'a>, Error> {
        self.push(Leaf::List(len.unwrap_or(0)))?;
        Ok(self.compound())
    }
    fn serialize_tuple(self, _: usize) -> Result<Compound<'a>, Error> {
        Ok(self.compound())
    }
    fn serialize_tuple_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Error> {
        Ok(self.compound())
    }
    fn serialize_tuple_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Error> {
        Ok(self.compound())
    }
    fn serialize_map(self, _: Option<usize>) -> Result<Self::SerializeMap, Error> {
        // The model has no maps; one added would need its keys here.
        Err(Error(format!(
            "{}: a map in the configuration model (not supported by the range check)",
            self.path
        )))
    }
    fn serialize_struct(self, _: &'static str, _: usize) -> Result<Compound<'a>, Error> {
        Ok(self.compound())
    }
    fn serialize_struct_variant(
        self,
        _: &'static str,
        _: u32,
        _: &'static str,
        _: usize,
    ) -> Result<Compound<'a>, Error> {
        Ok(self.compound())
    }
}

impl<'a> Leaves {
    fn compound(&'a mut self) -> Compound<'a> {
        let base = self.path.clone();
        Compound {
            leaves: self,
            base,
            index: 0,
        }
    }
}

impl ser::SerializeSeq for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.element(value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}

impl ser::SerializeTuple for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_element<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.element(value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}

impl ser::SerializeTupleStruct for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.element(value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}

impl ser::SerializeTupleVariant for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(&mut self, value: &T) -> Result<(), Error> {
        self.element(value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}

impl ser::SerializeStruct for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        self.field(key, value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}

impl ser::SerializeStructVariant for Compound<'_> {
    type Ok = ();
    type Error = Error;
    fn serialize_field<T: Serialize + ?Sized>(
        &mut self,
        key: &'static str,
        value: &T,
    ) -> Result<(), Error> {
        self.field(key, value)
    }
    fn end(self) -> Result<(), Error> {
        Ok(())
    }
}
