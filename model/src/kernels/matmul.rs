//! A checked front to the `gemm` crate (the matrix-product kernels burn-flex uses too).

/// A strided view of a row-major-or-not matrix inside a slice: element `(r, c)` is
/// `data[r * row_stride + c * col_stride]`.
#[derive(Clone, Copy)]
pub(crate) struct MatRef<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub row_stride: usize,
    pub col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A dense row-major `rows x cols` matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        MatRef { data, rows, cols, row_stride: cols, col_stride: 1 }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        MatRef { rows: self.cols, cols: self.rows, row_stride: self.col_stride, col_stride: self.row_stride, ..self }
    }

    /// Rows `start..start + count` (no copy).
    pub fn rows(self, start: usize, count: usize) -> Self {
        assert!(start + count <= self.rows, "row range out of bounds");
        let offset = if count == 0 { 0 } else { start * self.row_stride };
        MatRef { data: &self.data[offset.min(self.data.len())..], rows: count, ..self }
    }

    /// Columns `start..start + count` (no copy).
    pub fn cols(self, start: usize, count: usize) -> Self {
        assert!(start + count <= self.cols, "column range out of bounds");
        let offset = if count == 0 { 0 } else { start * self.col_stride };
        MatRef { data: &self.data[offset.min(self.data.len())..], cols: count, ..self }
    }

    fn check(&self) {
        if self.rows > 0 && self.cols > 0 {
            let last = (self.rows - 1) * self.row_stride + (self.cols - 1) * self.col_stride;
            assert!(last < self.data.len(), "matrix view exceeds its slice");
        }
    }
}

/// `dst = a · b` (or `dst += a · b` when `accumulate`), `dst` a `a.rows x b.cols` matrix at
/// `dst_ptr` with the given row stride and unit column stride.
///
/// # Safety
///
/// `dst_ptr` must be valid for writes (and reads when accumulating) of every element
/// `r * dst_row_stride + c` for `r < a.rows`, `c < b.cols`, and no other thread may touch those
/// elements during the call.
pub(crate) unsafe fn matmul_raw(dst_ptr: *mut f32, dst_row_stride: usize, a: MatRef, b: MatRef, accumulate: bool) {
    assert_eq!(a.cols, b.rows, "inner dimensions differ");
    a.check();
    b.check();
    if a.rows == 0 || b.cols == 0 {
        return;
    }
    if a.cols == 0 {
        if !accumulate {
            for r in 0..a.rows {
                // SAFETY: the caller guarantees the destination rows are valid and exclusive.
                unsafe { std::ptr::write_bytes(dst_ptr.add(r * dst_row_stride), 0, b.cols) };
            }
        }
        return;
    }
    // SAFETY: both views were bounds-checked above; the destination is the caller's promise.
    unsafe {
        gemm::gemm(
            a.rows,
            b.cols,
            a.cols,
            dst_ptr,
            1,
            dst_row_stride as isize,
            accumulate,
            a.data.as_ptr(),
            a.col_stride as isize,
            a.row_stride as isize,
            b.data.as_ptr(),
            b.col_stride as isize,
            b.row_stride as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// `dst = a · b` (or `+=`) into a dense row-major slice of `a.rows * b.cols` elements.
pub(crate) fn matmul(dst: &mut [f32], a: MatRef, b: MatRef, accumulate: bool) {
    assert_eq!(dst.len(), a.rows * b.cols, "destination size");
    // SAFETY: `dst` is an exclusive slice of exactly `a.rows x b.cols` row-major elements.
    unsafe { matmul_raw(dst.as_mut_ptr(), b.cols, a, b, accumulate) }
}

/// A raw pointer that tasks on several threads may share because each writes a disjoint part.
#[derive(Clone, Copy)]
pub(crate) struct SharedMut(pub *mut f32);
// SAFETY: only used to hand disjoint regions of one buffer to parallel tasks (see each use).
unsafe impl Send for SharedMut {}
unsafe impl Sync for SharedMut {}

impl SharedMut {
    /// The pointer `offset` elements on (a method, so closures capture the `Sync` wrapper and
    /// not the bare pointer).
    ///
    /// # Safety
    ///
    /// `offset` must lie within the buffer the pointer came from.
    pub unsafe fn at(&self, offset: usize) -> *mut f32 {
        // SAFETY: the caller keeps `offset` within the buffer.
        unsafe { self.0.add(offset) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: MatRef, b: MatRef) -> Vec<f32> {
        let mut out = vec![0.0; a.rows * b.cols];
        for r in 0..a.rows {
            for c in 0..b.cols {
                for k in 0..a.cols {
                    out[r * b.cols + c] +=
                        a.data[r * a.row_stride + k * a.col_stride] * b.data[k * b.row_stride + c * b.col_stride];
                }
            }
        }
        out
    }

    #[test]
    fn products_of_transposed_and_sliced_views_match_the_definition() {
        let a: Vec<f32> = (0..35).map(|i| (i as f32 * 0.37).sin()).collect();
        let b: Vec<f32> = (0..63).map(|i| (i as f32 * 0.11).cos()).collect();
        let a = MatRef::row_major(&a, 5, 7);
        let b = MatRef::row_major(&b, 7, 9);
        let mut out = vec![0.0; 45];
        matmul(&mut out, a, b, false);
        assert_eq!(out.len(), 45);
        for (x, y) in out.iter().zip(naive(a, b)) {
            assert!((x - y).abs() < 1e-5);
        }
        // (b^T)[2..6] columns: a 9x4 matrix from the transpose of b's rows 2..6.
        let bt = b.t().cols(2, 4);
        let c: Vec<f32> = (0..28).map(|i| i as f32 * 0.1).collect();
        let c = MatRef::row_major(&c, 4, 7);
        let mut out = vec![1.0; 9 * 7];
        matmul(&mut out, bt, c, true);
        for (x, y) in out.iter().zip(naive(bt, c)) {
            assert!((x - (y + 1.0)).abs() < 1e-4);
        }
    }
}
