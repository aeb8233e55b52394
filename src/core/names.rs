//! The names users pass for geometries, methods, boundaries and filters: one enum each, with
//! its canonical names in one list. The binding exports these lists to Python (so the
//! package, the CLI and the tests read them from here rather than spelling them again).

use crate::core::error::{Result, WfError};

/// Declares a named enum: `name()`, `ALL`, `NAMES` and a case-insensitive `FromStr`
/// (aliases accepted on input, never produced).
macro_rules! named_enum {
    ($(#[$meta:meta])* $name:ident, $what:literal, { $($(#[$vmeta:meta])* $variant:ident => $text:literal $(| $alias:literal)*),+ $(,)? }) => {
        $(#[$meta])*
        #[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
        pub enum $name {
            $($(#[$vmeta])* $variant),+
        }

        impl $name {
            pub const ALL: &'static [$name] = &[$($name::$variant),+];
            /// The canonical names, in declaration order.
            pub const NAMES: &'static [&'static str] = &[$($text),+];

            pub fn name(self) -> &'static str {
                match self {
                    $($name::$variant => $text),+
                }
            }
        }

        impl std::str::FromStr for $name {
            type Err = WfError;
            fn from_str(s: &str) -> Result<Self> {
                match s.to_ascii_lowercase().as_str() {
                    $($text $(| $alias)* => Ok($name::$variant),)+
                    _ => Err(WfError::UnknownName { what: $what, expected: Self::NAMES, got: s.to_string() }),
                }
            }
        }
    };
}

named_enum!(
    /// Sampling geometry (the paper's eqs. 1-3).
    Kind, "geometry kind", {
        Fried => "fried",
        Hudgin => "hudgin",
        Southwell => "southwell" | "shack-hartmann",
    }
);

named_enum!(
    /// How `LeastSquares` applies the reconstructor.
    Method, "least-squares method", {
        /// The matrix R = pinv(A) D, one product per frame.
        Dense => "dense",
        /// No matrix: one sparse forward/back substitution per frame.
        Sparse => "sparse",
        /// Dense while R fits in a quarter of the memory limit, else sparse.
        Auto => "auto",
    }
);

named_enum!(
    /// How a Fourier reconstructor fills the slopes its periodic grid needs but the sensor
    /// does not measure (see fourier.rs).
    Boundary, "Fourier boundary", {
        Periodic => "periodic",
        Extension => "extension",
        Mirror => "mirror",
        Gerchberg => "gerchberg",
    }
);

named_enum!(
    /// The Fourier filter for Fried slopes (other geometries have one filter each).
    Filter, "Fourier filter", {
        /// The least-squares inverse of the Fried model (eq. 1).
        LeastSquares => "least-squares",
        /// Poyneer, Gavel & Brase (2002): Fried slopes taken as Hudgin differences half a
        /// pitch off the grid.
        ModifiedHudgin => "modified-hudgin",
    }
);

named_enum!(
    /// How `centroids` finds a spot in its lenslet box (see centroid.rs).
    CentroidMethod, "centroid method", {
        /// Centre of gravity of the box.
        Cog => "cog",
        /// Thresholded CoG: a fraction of the lenslet's peak subtracted, pixels below it ignored.
        Tcog => "tcog",
        /// Weighted CoG: a Gaussian weight iterated onto the spot.
        Wcog => "wcog",
        /// Cross-correlation with a template, sub-pixel peak fit.
        Correlation => "correlation",
        /// CoG in a window around the brightest pixel.
        Brightest => "brightest",
    }
);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_aliases_parse() {
        for &k in Kind::ALL {
            assert_eq!(k.name().parse::<Kind>().unwrap(), k);
        }
        for &b in Boundary::ALL {
            assert_eq!(b.name().to_uppercase().parse::<Boundary>().unwrap(), b);
        }
        assert_eq!("Shack-Hartmann".parse::<Kind>().unwrap(), Kind::Southwell);
        assert_eq!(Method::NAMES, ["dense", "sparse", "auto"]);
        let err = "qr".parse::<Method>().unwrap_err().to_string();
        assert_eq!(err, "unknown least-squares method 'qr': expected one of 'dense', 'sparse', 'auto'");
        assert!("zernike".parse::<Kind>().is_err());
    }
}
