//! Small Arrow and parquet helpers shared by the dataset and chunk tables.

use std::fs::File;
use std::path::Path;
use std::sync::Arc;

use arrow::array::{
    Array, ArrayRef, BooleanArray, FixedSizeListArray, Float32Array, Int64Array, RecordBatch,
};
use arrow::datatypes::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::{
    ArrowReaderMetadata, ArrowReaderOptions, ParquetRecordBatchReaderBuilder,
};
use parquet::arrow::ArrowWriter;
use parquet::basic::Compression;
use parquet::file::properties::WriterProperties;

use crate::{Error, Result};

/// The list item field pyarrow and `datasets` use: `item`, nullable.
pub fn item_field(data_type: DataType) -> Arc<Field> {
    Arc::new(Field::new("item", data_type, true))
}

/// The type `fixed_size_list<item: T>[size]`.
pub fn fixed_list_type(item: DataType, size: usize) -> DataType {
    DataType::FixedSizeList(item_field(item), size as i32)
}

/// A fixed-size list array over `values` (length a multiple of `size`).
pub fn fixed_list(values: ArrayRef, size: usize) -> Result<ArrayRef> {
    let item = item_field(values.data_type().clone());
    FixedSizeListArray::try_new(item, size as i32, values, None)
        .map(|a| Arc::new(a) as ArrayRef)
        .map_err(|e| Error::invalid("fixed-size list", e.to_string()))
}

/// `fixed_size_list<float32>[size]` from row-major values.
pub fn fixed_list_f32(values: Vec<f32>, size: usize) -> Result<ArrayRef> {
    fixed_list(Arc::new(Float32Array::from(values)), size)
}

/// `fixed_size_list<bool>[size]` from row-major values.
pub fn fixed_list_bool(values: Vec<bool>, size: usize) -> Result<ArrayRef> {
    fixed_list(Arc::new(BooleanArray::from(values)), size)
}

/// `fixed_size_list<int64>[size]` from row-major values.
pub fn fixed_list_i64(values: Vec<i64>, size: usize) -> Result<ArrayRef> {
    fixed_list(Arc::new(Int64Array::from(values)), size)
}

/// Whether a table is written with dictionary encoding (LeRobot's tables) or plain (float-heavy
/// tables of our own, where dictionaries only cost time).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Dictionary {
    /// Dictionary encoding on, as LeRobot writes.
    On,
    /// Plain encoding.
    Off,
}

/// Writer settings: SNAPPY as LeRobot uses, dictionary encoding as asked.
pub fn writer_properties(dictionary: Dictionary) -> WriterProperties {
    WriterProperties::builder()
        .set_compression(Compression::SNAPPY)
        .set_dictionary_enabled(dictionary == Dictionary::On)
        .set_max_row_group_row_count(None)
        .set_created_by(format!("dpdata {}", env!("CARGO_PKG_VERSION")))
        .build()
}

/// Writes `groups` to `path`, one row group per batch.
pub fn write_row_groups(
    dictionary: Dictionary,
    path: &Path,
    schema: Arc<Schema>,
    groups: impl IntoIterator<Item = RecordBatch>,
) -> Result<()> {
    let mut writer = RowGroupWriter::create(dictionary, path, schema)?;
    for batch in groups {
        writer.write(&batch)?;
    }
    writer.close()
}

/// A parquet file written one row group per batch, as the batches come.
pub struct RowGroupWriter {
    writer: ArrowWriter<File>,
    path: std::path::PathBuf,
}

impl RowGroupWriter {
    /// Creates the file at `path` for batches of `schema`.
    pub fn create(dictionary: Dictionary, path: &Path, schema: Arc<Schema>) -> Result<Self> {
        let file = File::create(path).map_err(|e| Error::io(path, e))?;
        let writer = ArrowWriter::try_new(file, schema, Some(writer_properties(dictionary)))
            .map_err(|e| Error::parquet(path, e))?;
        Ok(RowGroupWriter {
            writer,
            path: path.to_path_buf(),
        })
    }

    /// The file being written.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Writes `batch` as one row group.
    pub fn write(&mut self, batch: &RecordBatch) -> Result<()> {
        let path = &self.path;
        self.writer
            .write(batch)
            .map_err(|e| Error::parquet(path, e))?;
        self.writer.flush().map_err(|e| Error::parquet(path, e))
    }

    /// Writes the footer.
    pub fn close(self) -> Result<()> {
        self.writer
            .close()
            .map_err(|e| Error::parquet(&self.path, e))?;
        Ok(())
    }
}

/// Reads every batch of a parquet file.
pub fn read_parquet(path: &Path) -> Result<(Arc<Schema>, Vec<RecordBatch>)> {
    read_parquet_rows(path, None, None)
}

/// Reads only the named top-level columns of a parquet file (those it lacks are left out); the
/// pages of the others are not read. LeRobot's `meta/episodes` holds a handful of columns a reader
/// needs beside hundreds of per-episode statistics.
pub fn read_parquet_columns(path: &Path, names: &[&str]) -> Result<Vec<RecordBatch>> {
    use parquet::arrow::ProjectionMask;
    let builder = open_parquet(path)?;
    let roots: Vec<usize> = builder
        .parquet_schema()
        .root_schema()
        .get_fields()
        .iter()
        .enumerate()
        .filter(|(_, field)| names.contains(&field.name()))
        .map(|(index, _)| index)
        .collect();
    let mask = ProjectionMask::roots(builder.parquet_schema(), roots);
    builder
        .with_projection(mask)
        .with_batch_size(65_536)
        .build()
        .map_err(|e| Error::parquet(path, e))?
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::arrow(path, e))
}

/// A parquet file's footer, parsed once for several reads of its rows.
pub fn read_parquet_footer(path: &Path) -> Result<ArrowReaderMetadata> {
    crate::parquet_footer::check(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    contained(path, || {
        ArrowReaderMetadata::load(&file, ArrowReaderOptions::default())
    })?
    .map_err(|e| Error::parquet(path, e))
}

/// A reader of the parquet file at `path`, its footer checked first ([`crate::parquet_footer`]).
fn open_parquet(path: &Path) -> Result<ParquetRecordBatchReaderBuilder<File>> {
    crate::parquet_footer::check(path)?;
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    contained(path, || ParquetRecordBatchReaderBuilder::try_new(file))?
        .map_err(|e| Error::parquet(path, e))
}

/// `parse` (the `parquet` crate reading a footer) with a panic turned into an error naming `path`:
/// the Arrow schema a footer may embed is decoded by `arrow-ipc`, which unwraps what a damaged or
/// hostile schema leaves out (found by the `lerobot_check` fuzz target).
fn contained<T>(path: &Path, parse: impl FnOnce() -> T) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(parse)).map_err(|_| {
        Error::format(
            path,
            "parquet footer: its embedded Arrow schema is damaged (the parquet crate gave up on it)",
        )
    })
}

/// Reads the rows `rows` of a parquet file (all when `None`; the pages of the others are skipped),
/// with its footer when already parsed.
pub fn read_parquet_rows(
    path: &Path,
    footer: Option<&ArrowReaderMetadata>,
    rows: Option<std::ops::Range<usize>>,
) -> Result<(Arc<Schema>, Vec<RecordBatch>)> {
    use parquet::arrow::arrow_reader::{RowSelection, RowSelector};
    let mut builder = match footer {
        Some(footer) => {
            let file = File::open(path).map_err(|e| Error::io(path, e))?;
            ParquetRecordBatchReaderBuilder::new_with_metadata(file, footer.clone())
        }
        None => open_parquet(path)?,
    };
    let schema = builder.schema().clone();
    if let Some(rows) = rows {
        // Only the row groups that hold the rows are opened; the selection skips within them.
        let mut groups = Vec::new();
        let (mut first_row, mut row) = (None, 0);
        for (index, group) in builder.metadata().row_groups().iter().enumerate() {
            let n = usize::try_from(group.num_rows()).unwrap_or(0);
            if row + n > rows.start && row < rows.end {
                groups.push(index);
                first_row.get_or_insert(row);
            }
            row += n;
        }
        let skip = rows.start - first_row.unwrap_or(rows.start);
        builder = builder
            .with_row_groups(groups)
            .with_row_selection(RowSelection::from(vec![
                RowSelector::skip(skip),
                RowSelector::select(rows.len()),
            ]));
    }
    let reader = builder
        .with_batch_size(65_536)
        .build()
        .map_err(|e| Error::parquet(path, e))?;
    let batches = reader
        .collect::<std::result::Result<Vec<_>, _>>()
        .map_err(|e| Error::arrow(path, e))?;
    Ok((schema, batches))
}

/// The named column of a batch, or an error naming the file and column.
pub fn column<'a>(batch: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a ArrayRef> {
    batch
        .column_by_name(name)
        .ok_or_else(|| Error::format(path, format!("missing column `{name}`")))
}

/// A float64 (or float32) array as f64 values: times, which f32 would round.
pub fn to_f64_values(array: &dyn Array, what: &str, path: &Path) -> Result<Vec<f64>> {
    use arrow::array::AsArray;
    use arrow::datatypes as t;
    match array.data_type() {
        DataType::Float64 => Ok(array.as_primitive::<t::Float64Type>().values().to_vec()),
        _ => Ok(to_f32_values(array, what, path)?
            .into_iter()
            .map(f64::from)
            .collect()),
    }
}

/// Any numeric (or boolean) array as f32 values; lists are flattened.
pub fn to_f32_values(array: &dyn Array, what: &str, path: &Path) -> Result<Vec<f32>> {
    use arrow::array::AsArray;
    use arrow::datatypes as t;
    let bad = || {
        Error::format(
            path,
            format!(
                "column `{what}` has type {}, not a number or a list of numbers",
                array.data_type()
            ),
        )
    };
    Ok(match array.data_type() {
        DataType::Float32 => array.as_primitive::<t::Float32Type>().values().to_vec(),
        DataType::Float64 => array
            .as_primitive::<t::Float64Type>()
            .values()
            .iter()
            .map(|v| *v as f32)
            .collect(),
        DataType::Int64 => array
            .as_primitive::<t::Int64Type>()
            .values()
            .iter()
            .map(|v| *v as f32)
            .collect(),
        DataType::Int32 => array
            .as_primitive::<t::Int32Type>()
            .values()
            .iter()
            .map(|v| *v as f32)
            .collect(),
        DataType::Int16 => array
            .as_primitive::<t::Int16Type>()
            .values()
            .iter()
            .map(|v| f32::from(*v))
            .collect(),
        DataType::Int8 => array
            .as_primitive::<t::Int8Type>()
            .values()
            .iter()
            .map(|v| f32::from(*v))
            .collect(),
        DataType::UInt8 => array
            .as_primitive::<t::UInt8Type>()
            .values()
            .iter()
            .map(|v| f32::from(*v))
            .collect(),
        DataType::Float16 => array
            .as_primitive::<t::Float16Type>()
            .values()
            .iter()
            .map(|v| v.to_f32())
            .collect(),
        DataType::Boolean => array
            .as_boolean()
            .iter()
            .map(|v| f32::from(u8::from(v.unwrap_or(false))))
            .collect(),
        DataType::FixedSizeList(_, _) => {
            let list = array.as_fixed_size_list();
            let size = list.value_length() as usize;
            let values = to_f32_values(list.values().as_ref(), what, path)?;
            let start = list.offset() * size;
            values[start..start + list.len() * size].to_vec()
        }
        DataType::List(_) => {
            let list = array.as_list::<i32>();
            let values = to_f32_values(list.values().as_ref(), what, path)?;
            let offsets = list.value_offsets();
            values[offsets[0] as usize..offsets[list.len()] as usize].to_vec()
        }
        DataType::LargeList(_) => {
            let list = array.as_list::<i64>();
            let values = to_f32_values(list.values().as_ref(), what, path)?;
            let offsets = list.value_offsets();
            values[offsets[0] as usize..offsets[list.len()] as usize].to_vec()
        }
        _ => return Err(bad()),
    })
}

/// An integer column as i64 values.
pub fn to_i64_values(array: &dyn Array, what: &str, path: &Path) -> Result<Vec<i64>> {
    use arrow::array::AsArray;
    use arrow::datatypes as t;
    Ok(match array.data_type() {
        DataType::Int64 => array.as_primitive::<t::Int64Type>().values().to_vec(),
        DataType::Int32 => array
            .as_primitive::<t::Int32Type>()
            .values()
            .iter()
            .map(|v| i64::from(*v))
            .collect(),
        DataType::UInt32 => array
            .as_primitive::<t::UInt32Type>()
            .values()
            .iter()
            .map(|v| i64::from(*v))
            .collect(),
        DataType::UInt64 => array
            .as_primitive::<t::UInt64Type>()
            .values()
            .iter()
            .map(|v| *v as i64)
            .collect(),
        _ => {
            return Err(Error::format(
                path,
                format!(
                    "column `{what}` has type {}, not an integer",
                    array.data_type()
                ),
            ))
        }
    })
}

/// A boolean fixed-size list column's values.
pub fn to_bool_values(array: &dyn Array, what: &str, path: &Path) -> Result<Vec<bool>> {
    use arrow::array::AsArray;
    match array.data_type() {
        DataType::FixedSizeList(_, _) => {
            let list = array.as_fixed_size_list();
            let size = list.value_length() as usize;
            let values = to_bool_values(list.values().as_ref(), what, path)?;
            Ok(values[list.offset() * size..(list.offset() + list.len()) * size].to_vec())
        }
        DataType::Boolean => Ok(array
            .as_boolean()
            .iter()
            .map(|v| v.unwrap_or(false))
            .collect()),
        other => Err(Error::format(
            path,
            format!("column `{what}` has type {other}, not booleans"),
        )),
    }
}
