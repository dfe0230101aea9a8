//! Loop dimensions for the hot kernels (EM, gating, the field and its gradient): written once
//! over [`Dim`], instantiated for the dimensions training uses.

/// The dimension of a hot loop: a compile-time constant for the sizes training uses (the loops
/// unroll and lose their bounds checks) or a run-time value for the rest. Same arithmetic, in
/// the same order, either way.
pub(crate) trait Dim: Copy {
    /// The dimension.
    fn get(self) -> usize;
}

/// A dimension known at compile time.
#[derive(Clone, Copy)]
pub(crate) struct Fixed<const N: usize>;

impl<const N: usize> Dim for Fixed<N> {
    #[inline(always)]
    fn get(self) -> usize {
        N
    }
}

/// A dimension known at run time.
#[derive(Clone, Copy)]
pub(crate) struct Dynamic(pub(crate) usize);

impl Dim for Dynamic {
    #[inline(always)]
    fn get(self) -> usize {
        self.0
    }
}
