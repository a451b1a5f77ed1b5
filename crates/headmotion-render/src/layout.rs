//! Crowd layouts: the near-square [`Grid`] faces are laid out in, and [`CrowdLayout`], the
//! characters of a crowd each with its partner beside it, in cells that fit a window:
//!
//! ```text
//! cols = max(1, ceil(sqrt(n)))    rows = max(1, ceil(n / cols))    face i at (i mod cols, i / cols)
//! ```

/// Columns and rows of a grid of faces, filled row by row.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Grid {
    /// Cells per row (at least 1).
    pub cols: usize,
    /// Rows (at least 1).
    pub rows: usize,
}

impl Grid {
    /// The near-square grid of `n` faces: `ceil(sqrt(n))` columns (module doc).
    pub fn square(n: usize) -> Grid {
        Grid::with_cols(n, (n as f64).sqrt().ceil().max(1.0) as usize)
    }

    /// `n` faces in `cols` columns (taken as at least 1): `ceil(n / cols)` rows, at least 1.
    pub fn with_cols(n: usize, cols: usize) -> Grid {
        let cols = cols.max(1);
        Grid {
            cols,
            rows: n.div_ceil(cols).max(1),
        }
    }

    /// Column and row of face `i`.
    pub fn cell(&self, i: usize) -> (usize, usize) {
        (i % self.cols, i / self.cols)
    }
}

/// A crowd on screen: the characters in a [`Grid::square`] of their own and, with partners, each
/// character's partner in the cell to its right (the grid's columns doubled).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct CrowdLayout {
    /// The characters' grid.
    pub characters: Grid,
    /// Whether every character has its partner beside it.
    pub partners: bool,
}

impl CrowdLayout {
    /// `characters` characters, with or without their partners.
    pub fn new(characters: usize, partners: bool) -> CrowdLayout {
        CrowdLayout {
            characters: Grid::square(characters),
            partners,
        }
    }

    /// Cells per row.
    pub fn cols(&self) -> usize {
        if self.partners {
            2 * self.characters.cols
        } else {
            self.characters.cols
        }
    }

    /// Rows.
    pub fn rows(&self) -> usize {
        self.characters.rows
    }

    /// The cell (column, row) of character `i`; its partner's is the next column.
    pub fn cell(&self, i: usize) -> (usize, usize) {
        let (c, r) = self.characters.cell(i);
        (if self.partners { 2 * c } else { c }, r)
    }

    /// The side in whole pixels of the largest square cells that fit `width` x `height` pixels with
    /// neither side of the canvas above `max_side`; at least 8.
    pub fn fit_cell(&self, width: f32, height: f32, max_side: f32) -> u32 {
        let (cols, rows) = (self.cols(), self.rows());
        (width / cols as f32)
            .min(height / rows as f32)
            .min(max_side / cols.max(rows) as f32)
            .max(8.0)
            .floor() as u32
    }

    /// The canvas size in pixels for `cell`-pixel cells: `[cell cols, cell rows]`.
    pub fn canvas_size(&self, cell: u32) -> [u32; 2] {
        [cell * self.cols() as u32, cell * self.rows() as u32]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grids_are_near_square_and_filled_row_by_row() {
        let dims = |g: Grid| (g.cols, g.rows);
        assert_eq!(dims(Grid::square(0)), (1, 1));
        assert_eq!(dims(Grid::square(1)), (1, 1));
        assert_eq!(dims(Grid::square(5)), (3, 2));
        assert_eq!(dims(Grid::square(16)), (4, 4));
        assert_eq!(dims(Grid::square(17)), (5, 4));
        assert_eq!(dims(Grid::with_cols(7, 0)), (1, 7));
        assert_eq!(Grid::square(5).cell(4), (1, 1));
        let pairs = CrowdLayout::new(5, true);
        assert_eq!((pairs.cols(), pairs.rows(), pairs.cell(4)), (6, 2, (2, 1)));
        assert_eq!(pairs.fit_cell(600.0, 1000.0, 1024.0), 100);
        assert_eq!(pairs.fit_cell(10.0, 10.0, 1024.0), 8);
        assert_eq!(
            CrowdLayout::new(1, false).fit_cell(5000.0, 900.5, 1024.0),
            900
        );
        assert_eq!(pairs.canvas_size(100), [600, 200]);
    }
}
