//! glTF 2.0 scene loading (being written).
