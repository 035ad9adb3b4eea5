//! The Arrow Flight SQL endpoint of `raidstore serve`: read-only SQL over every
//! table and view `raidstore sql` has, each query on the tables' latest committed
//! versions ([`LiveSession`]).
//!
//! Handles are stateless: a prepared statement's handle is its SQL (plus its bound
//! parameters, once bound), so any replica of the endpoint can serve any call and
//! nothing is held per client.

use crate::error::ServiceError;
use crate::health::Health;
use crate::live::LiveSession;
use crate::messages::{pieces, MAX_MESSAGE_DATA};
use arrow_flight::encode::FlightDataEncoderBuilder;
use arrow_flight::error::FlightError;
use arrow_flight::flight_service_server::FlightService;
use arrow_flight::sql::metadata::{SqlInfoData, SqlInfoDataBuilder};
use arrow_flight::sql::server::{FlightSqlService, PeekableFlightDataStream};
use arrow_flight::sql::{
    ActionClosePreparedStatementRequest, ActionCreatePreparedStatementRequest,
    ActionCreatePreparedStatementResult, Any, CommandGetCatalogs, CommandGetDbSchemas,
    CommandGetSqlInfo, CommandGetTableTypes, CommandGetTables, CommandPreparedStatementQuery,
    CommandPreparedStatementUpdate, CommandStatementIngest, CommandStatementQuery,
    CommandStatementUpdate, DoPutPreparedStatementResult, ProstMessageExt, SqlInfo,
    TicketStatementQuery,
};
use arrow_flight::{
    Action, ActionType, FlightDescriptor, FlightEndpoint, FlightInfo, IpcMessage, SchemaAsIpc,
    Ticket,
};
use futures::{stream, TryStreamExt};
use prost::Message;
use raid_store::datafusion::common::ParamValues;
use raid_store::datafusion::execution::memory_pool::MemoryReservation;
use raid_store::datafusion::prelude::{DataFrame, SessionContext};
use raid_store::datafusion::scalar::ScalarValue;
use raid_store::deltalake::arrow::datatypes::{Schema, SchemaRef};
use raid_store::deltalake::arrow::ipc::writer::IpcWriteOptions;
use raid_store::deltalake::arrow::record_batch::{RecordBatch, RecordBatchOptions};
use raid_store::output::{collect_read_only_held, plan_read_only, HeldResult};
use raid_store::session::{one_query, QueryLimits, SharedMemory};
use raid_store::{Store, StoreError};
use std::pin::Pin;
use std::sync::{Arc, OnceLock};
use tonic::{Request, Response, Status};

/// Catalog and schema every table is registered under (as in `raidstore sql`).
const CATALOG: &str = "raidstore";
const SCHEMA: &str = "public";

/// The Flight action that reports the endpoint's health as JSON.
pub const HEALTHZ: &str = "healthz";

/// The Flight SQL service over one store.
pub struct SqlEndpoint {
    sessions: LiveSession,
    plans: std::sync::Mutex<PlanCache>,
    health: Arc<Health>,
    /// Memory all running queries draw from together (`None`: each only its own).
    shared: Option<SharedMemory>,
}

/// Most plans kept for one session (the cache is emptied when it is full).
const MAX_PLANS: usize = 256;

/// Statements already planned on the current session, by their encoded handle, so
/// that the GetFlightInfo and the DoGet of one query plan it once, and a dashboard's
/// repeated query is planned once per data version.
#[derive(Default)]
struct PlanCache {
    /// The session the plans were made on (a new session empties the cache).
    session: String,
    plans: std::collections::HashMap<Vec<u8>, DataFrame>,
}

impl PlanCache {
    /// The plan of `key` on session `ctx`, if kept.
    fn get(&mut self, ctx: &SessionContext, key: &[u8]) -> Option<DataFrame> {
        if self.session != ctx.session_id() {
            self.session = ctx.session_id();
            self.plans.clear();
        }
        self.plans.get(key).cloned()
    }

    /// Keeps `df` as the plan of `key` on session `ctx`.
    fn put(&mut self, ctx: &SessionContext, key: Vec<u8>, df: &DataFrame) {
        if self.session != ctx.session_id() {
            return; // planned on a session that was replaced meanwhile
        }
        if self.plans.len() >= MAX_PLANS {
            self.plans.clear();
        }
        self.plans.insert(key, df.clone());
    }
}

impl SqlEndpoint {
    /// An endpoint over `store`, each query bounded by `limits`, run in process or
    /// on the Ballista `cluster` (df://HOST:PORT).
    pub fn new(
        store: Store,
        limits: QueryLimits,
        health: Arc<Health>,
        cluster: Option<String>,
    ) -> SqlEndpoint {
        SqlEndpoint {
            sessions: LiveSession::new(store, limits).on_cluster(cluster),
            plans: Default::default(),
            health,
            shared: None,
        }
    }

    /// The endpoint with every query also drawing from `shared`, so that the
    /// queries running at once hold at most its size together.
    pub fn with_shared_memory(self, shared: Option<SharedMemory>) -> SqlEndpoint {
        SqlEndpoint { shared, ..self }
    }

    /// A session on the latest committed version of every table.
    async fn session(&self) -> Result<SessionContext, Status> {
        self.sessions.get().await.map_err(service_status)
    }

    /// The plan of a statement, with its parameters bound, on the latest data:
    /// kept from an earlier call on the same session, or made now.
    async fn plan(&self, s: &Statement) -> Result<(SessionContext, DataFrame), Status> {
        let ctx = self.session().await?;
        let key = s.encode_to_vec();
        let kept = self.plans.lock().expect("plan cache lock").get(&ctx, &key);
        let df = match kept {
            Some(df) => df,
            None => {
                let df = self.plan_on(&ctx, s).await?;
                self.plans
                    .lock()
                    .expect("plan cache lock")
                    .put(&ctx, key, &df);
                df
            }
        };
        Ok((ctx, df))
    }

    /// Plans a statement on `ctx`, binding its parameters.
    async fn plan_on(&self, ctx: &SessionContext, s: &Statement) -> Result<DataFrame, Status> {
        let mut df = plan_read_only(ctx, &s.query).await.map_err(store_status)?;
        if !s.params.is_empty() {
            let params = cast_to_placeholders(&df, s.params()?)?;
            df = df
                .with_param_values(ParamValues::List(
                    params.into_iter().map(Into::into).collect(),
                ))
                .map_err(|e| store_status(e.into()))?;
        }
        Ok(df)
    }

    /// The FlightInfo of a statement: its schema and one endpoint whose ticket is `ticket`.
    async fn flight_info(
        &self,
        s: &Statement,
        ticket: Vec<u8>,
        descriptor: FlightDescriptor,
    ) -> Result<Response<FlightInfo>, Status> {
        let (_, df) = self.plan(s).await?;
        let info = FlightInfo::new()
            .try_with_schema(df.schema().as_arrow())
            .map_err(|e| Status::internal(e.to_string()))?
            .with_endpoint(FlightEndpoint::new().with_ticket(Ticket::new(ticket)))
            .with_descriptor(descriptor);
        Ok(Response::new(info))
    }

    /// Runs a statement and streams its rows. Each batch carries exactly the plan's
    /// schema, nullability included, which is what the FlightInfo announced. The
    /// statement runs with a memory pool of its own (within the shared memory, if
    /// any), and its result stays counted there until it is sent.
    async fn execute(&self, s: &Statement) -> Result<Response<DoGetStream>, Status> {
        let (_, df) = self.plan(s).await?;
        let schema: SchemaRef = df.schema().inner().clone();
        let (ctx, df) = one_query(df, self.shared.as_ref()).map_err(store_status)?;
        let HeldResult {
            batches,
            reservation,
        } = collect_read_only_held(&ctx, df)
            .await
            .map_err(store_status)?;
        let batches = batches
            .into_iter()
            .map(|b| with_schema(&schema, b))
            .collect::<Result<Vec<_>, _>>()?;
        Ok(encode(schema, batches, Some(reservation)))
    }

    /// Every table and view of the session, with its type and schema.
    async fn tables(&self) -> Result<Vec<(String, String, SchemaRef)>, Status> {
        let ctx = self.session().await?;
        let names = ctx
            .catalog(CATALOG)
            .and_then(|c| c.schema(SCHEMA))
            .ok_or_else(|| Status::internal("the session has no raidstore.public schema"))?;
        let mut out = Vec::new();
        let mut table_names = names.table_names();
        table_names.sort();
        for name in table_names {
            let Some(t) = names
                .table(&name)
                .await
                .map_err(|e| store_status(e.into()))?
            else {
                continue;
            };
            let kind = match t.table_type() {
                raid_store::datafusion::datasource::TableType::View => "VIEW",
                _ => "TABLE",
            };
            out.push((name, kind.to_string(), t.schema()));
        }
        Ok(out)
    }
}

/// The stream type of every DoGet.
type DoGetStream = <SqlEndpoint as FlightService>::DoGetStream;

/// A statement as its handle carries it: the SQL and, once bound, its parameters
/// (one row, as an Arrow IPC stream).
#[derive(Clone, PartialEq, prost::Message)]
struct Statement {
    #[prost(string, tag = "1")]
    query: String,
    #[prost(bytes = "vec", tag = "2")]
    params: Vec<u8>,
}

impl Statement {
    fn new(query: String) -> Statement {
        Statement {
            query,
            params: Vec::new(),
        }
    }

    #[allow(clippy::result_large_err)]
    fn decode_handle(handle: &[u8]) -> Result<Statement, Status> {
        Statement::decode(handle)
            .map_err(|e| Status::invalid_argument(format!("not a raidstore statement handle: {e}")))
    }

    /// The bound parameters as `$1`, `$2`, … values: the first row of the batch.
    #[allow(clippy::result_large_err)]
    fn params(&self) -> Result<Vec<ScalarValue>, Status> {
        let reader = raid_store::deltalake::arrow::ipc::reader::StreamReader::try_new(
            std::io::Cursor::new(&self.params),
            None,
        )
        .map_err(|e| Status::invalid_argument(format!("parameters: {e}")))?;
        let batch = reader
            .into_iter()
            .next()
            .transpose()
            .map_err(|e| Status::invalid_argument(format!("parameters: {e}")))?;
        let Some(batch) = batch.filter(|b| b.num_rows() > 0) else {
            return Ok(Vec::new());
        };
        if batch.num_rows() > 1 {
            return Err(Status::invalid_argument(
                "parameters: one row per execution (bind each row and execute it)",
            ));
        }
        batch
            .columns()
            .iter()
            .map(|c| {
                ScalarValue::try_from_array(c, 0)
                    .map_err(|e| Status::invalid_argument(format!("parameters: {e}")))
            })
            .collect()
    }
}

/// `params` cast to the types the plan infers for `$1`, `$2`, …: a client binds a
/// Python int as Int64 where the column compared with it is Int32.
#[allow(clippy::result_large_err)]
fn cast_to_placeholders(
    df: &DataFrame,
    params: Vec<ScalarValue>,
) -> Result<Vec<ScalarValue>, Status> {
    let types = df
        .logical_plan()
        .get_parameter_types()
        .map_err(|e| store_status(e.into()))?;
    params
        .into_iter()
        .enumerate()
        .map(|(i, v)| match types.get(&format!("${}", i + 1)) {
            Some(Some(t)) if !v.is_null() && &v.data_type() != t => v
                .cast_to(t)
                .map_err(|e| Status::invalid_argument(format!("parameter ${}: {e}", i + 1))),
            _ => Ok(v),
        })
        .collect()
}

/// `batch` relabelled with `schema` (the same columns; the plan's field names and
/// nullability), refused if its columns do not fit.
#[allow(clippy::result_large_err)]
fn with_schema(schema: &SchemaRef, batch: RecordBatch) -> Result<RecordBatch, Status> {
    let opts = RecordBatchOptions::new().with_row_count(Some(batch.num_rows()));
    RecordBatch::try_new_with_options(schema.clone(), batch.columns().to_vec(), &opts)
        .map_err(|e| Status::internal(format!("result does not match its plan's schema: {e}")))
}

/// `batches` as a Flight data stream that starts with `schema`: messages of at
/// most [`MAX_MESSAGE_DATA`] of buffers each (or one row), every one compacted to
/// the bytes its rows reference, made one at a time as the client reads. `held`
/// (the result's memory) is released when the stream ends or is dropped.
fn encode(
    schema: SchemaRef,
    batches: Vec<RecordBatch>,
    held: Option<MemoryReservation>,
) -> Response<DoGetStream> {
    let cut = batches
        .into_iter()
        .flat_map(|b| pieces(b, MAX_MESSAGE_DATA))
        .map(|p| p.map_err(FlightError::from));
    let stream = FlightDataEncoderBuilder::new()
        // The pieces are cut to size already; the encoder's own split would slice
        // them again, and a slice of a view array carries all of its buffers.
        .with_max_flight_data_size(usize::MAX)
        .with_schema(schema)
        .build(stream::iter(Holding {
            items: cut,
            _held: held,
        }))
        .map_err(Status::from);
    Response::new(Box::pin(stream))
}

/// An iterator that keeps a memory reservation for as long as it lives.
struct Holding<I> {
    items: I,
    _held: Option<MemoryReservation>,
}

impl<I: Iterator> Iterator for Holding<I> {
    type Item = I::Item;
    fn next(&mut self) -> Option<I::Item> {
        self.items.next()
    }
}

/// The gRPC status of a store error: a refused write is PERMISSION_DENIED, a bad
/// query INVALID_ARGUMENT, the limits RESOURCE_EXHAUSTED and DEADLINE_EXCEEDED.
/// The gRPC status of a failure to make a session: a store error's own, else internal.
fn service_status(e: ServiceError) -> Status {
    match e {
        ServiceError::Store(e) => store_status(e),
        e => Status::internal(e.to_string()),
    }
}

fn store_status(e: StoreError) -> Status {
    match e {
        StoreError::ReadOnly(m) => Status::permission_denied(format!(
            "the raidstore endpoint is read-only, statement refused ({m})"
        )),
        e @ StoreError::Sql(_) => Status::invalid_argument(e.to_string()),
        e @ (StoreError::MemoryLimit { .. } | StoreError::TotalMemory { .. }) => {
            Status::resource_exhausted(e.to_string())
        }
        e @ StoreError::Timeout(_) => Status::deadline_exceeded(e.to_string()),
        e => Status::internal(e.to_string()),
    }
}

/// Refuses every call that would write, whatever its form.
fn read_only(what: &str) -> Status {
    Status::permission_denied(format!(
        "the raidstore endpoint is read-only: {what} refused; use the raidstore subcommands to change the store"
    ))
}

/// What GetSqlInfo reports: the server's name and version, and that it is read-only.
fn sql_info() -> &'static SqlInfoData {
    static INFO: OnceLock<SqlInfoData> = OnceLock::new();
    INFO.get_or_init(|| {
        let mut b = SqlInfoDataBuilder::new();
        b.append(SqlInfo::FlightSqlServerName, "raidstore");
        b.append(SqlInfo::FlightSqlServerVersion, env!("CARGO_PKG_VERSION"));
        b.append(SqlInfo::FlightSqlServerArrowVersion, "1.3");
        b.append(SqlInfo::FlightSqlServerReadOnly, true);
        b.build().expect("static SQL info builds")
    })
}

/// The IPC bytes of `schema`.
#[allow(clippy::result_large_err)]
fn schema_bytes(schema: &Schema) -> Result<prost::bytes::Bytes, Status> {
    let IpcMessage(bytes) = SchemaAsIpc::new(schema, &IpcWriteOptions::default())
        .try_into()
        .map_err(|e: raid_store::deltalake::arrow::error::ArrowError| {
            Status::internal(e.to_string())
        })?;
    Ok(bytes)
}

/// One record batch as a DoGet stream.
#[allow(clippy::result_large_err)]
fn one_batch(
    batch: Result<RecordBatch, impl std::fmt::Display>,
) -> Result<Response<DoGetStream>, Status> {
    let batch = batch.map_err(|e| Status::internal(e.to_string()))?;
    Ok(encode(batch.schema(), vec![batch], None))
}

/// The FlightInfo of a metadata command: its schema, and a ticket that is the command.
#[allow(clippy::result_large_err)]
fn metadata_info(
    schema: &Schema,
    command: Any,
    descriptor: FlightDescriptor,
) -> Result<Response<FlightInfo>, Status> {
    let info = FlightInfo::new()
        .try_with_schema(schema)
        .map_err(|e| Status::internal(e.to_string()))?
        .with_endpoint(FlightEndpoint::new().with_ticket(Ticket::new(command.encode_to_vec())))
        .with_descriptor(descriptor);
    Ok(Response::new(info))
}

#[tonic::async_trait]
impl FlightSqlService for SqlEndpoint {
    type FlightService = SqlEndpoint;

    async fn get_flight_info_statement(
        &self,
        query: CommandStatementQuery,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let s = Statement::new(query.query);
        let ticket = TicketStatementQuery {
            statement_handle: s.encode_to_vec().into(),
        };
        self.flight_info(&s, ticket.as_any().encode_to_vec(), request.into_inner())
            .await
    }

    async fn do_get_statement(
        &self,
        ticket: TicketStatementQuery,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        self.execute(&Statement::decode_handle(&ticket.statement_handle)?)
            .await
    }

    async fn do_action_create_prepared_statement(
        &self,
        query: ActionCreatePreparedStatementRequest,
        _request: Request<Action>,
    ) -> Result<ActionCreatePreparedStatementResult, Status> {
        if query.transaction_id.is_some() {
            return Err(read_only("a transaction"));
        }
        let s = Statement::new(query.query);
        let (_, df) = self.plan(&s).await?;
        Ok(ActionCreatePreparedStatementResult {
            prepared_statement_handle: s.encode_to_vec().into(),
            dataset_schema: schema_bytes(df.schema().as_arrow())?,
            parameter_schema: Default::default(),
        })
    }

    async fn do_action_close_prepared_statement(
        &self,
        _query: ActionClosePreparedStatementRequest,
        _request: Request<Action>,
    ) -> Result<(), Status> {
        Ok(()) // stateless handles: nothing to free
    }

    async fn do_put_prepared_statement_query(
        &self,
        query: CommandPreparedStatementQuery,
        request: Request<PeekableFlightDataStream>,
    ) -> Result<DoPutPreparedStatementResult, Status> {
        let mut s = Statement::decode_handle(&query.prepared_statement_handle)?;
        let data = request.into_inner().map_err(|e| e.into());
        let batches: Vec<RecordBatch> =
            arrow_flight::decode::FlightRecordBatchStream::new_from_flight_data(data)
                .try_collect()
                .await?;
        let mut buf = Vec::new();
        if let Some(first) = batches.first() {
            let mut w = raid_store::deltalake::arrow::ipc::writer::StreamWriter::try_new(
                &mut buf,
                &first.schema(),
            )
            .map_err(|e| Status::internal(e.to_string()))?;
            for b in &batches {
                w.write(b).map_err(|e| Status::internal(e.to_string()))?;
            }
            w.finish().map_err(|e| Status::internal(e.to_string()))?;
        }
        s.params = buf;
        s.params()?; // refuse unusable parameters now, not at execution
        Ok(DoPutPreparedStatementResult {
            prepared_statement_handle: Some(s.encode_to_vec().into()),
        })
    }

    async fn get_flight_info_prepared_statement(
        &self,
        cmd: CommandPreparedStatementQuery,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let s = Statement::decode_handle(&cmd.prepared_statement_handle)?;
        self.flight_info(&s, cmd.as_any().encode_to_vec(), request.into_inner())
            .await
    }

    async fn do_get_prepared_statement(
        &self,
        cmd: CommandPreparedStatementQuery,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        self.execute(&Statement::decode_handle(&cmd.prepared_statement_handle)?)
            .await
    }

    async fn do_put_statement_update(
        &self,
        _ticket: CommandStatementUpdate,
        _request: Request<PeekableFlightDataStream>,
    ) -> Result<i64, Status> {
        Err(read_only("an update statement"))
    }

    async fn do_put_prepared_statement_update(
        &self,
        _query: CommandPreparedStatementUpdate,
        _request: Request<PeekableFlightDataStream>,
    ) -> Result<i64, Status> {
        Err(read_only("an update statement"))
    }

    async fn do_put_statement_ingest(
        &self,
        _ticket: CommandStatementIngest,
        _request: Request<PeekableFlightDataStream>,
    ) -> Result<i64, Status> {
        Err(read_only("bulk ingestion"))
    }

    async fn get_flight_info_sql_info(
        &self,
        query: CommandGetSqlInfo,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let schema = query.clone().into_builder(sql_info()).schema();
        metadata_info(&schema, query.as_any(), request.into_inner())
    }

    async fn do_get_sql_info(
        &self,
        query: CommandGetSqlInfo,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        one_batch(query.into_builder(sql_info()).build())
    }

    async fn get_flight_info_catalogs(
        &self,
        query: CommandGetCatalogs,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let schema = query.into_builder().schema();
        metadata_info(&schema, query.as_any(), request.into_inner())
    }

    async fn do_get_catalogs(
        &self,
        query: CommandGetCatalogs,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        let mut b = query.into_builder();
        b.append(CATALOG);
        one_batch(b.build())
    }

    async fn get_flight_info_schemas(
        &self,
        query: CommandGetDbSchemas,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let schema = query.clone().into_builder().schema();
        metadata_info(&schema, query.as_any(), request.into_inner())
    }

    async fn do_get_schemas(
        &self,
        query: CommandGetDbSchemas,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        let mut b = query.into_builder();
        b.append(CATALOG, SCHEMA);
        one_batch(b.build())
    }

    async fn get_flight_info_table_types(
        &self,
        query: CommandGetTableTypes,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let schema = query.into_builder().schema();
        metadata_info(&schema, query.as_any(), request.into_inner())
    }

    async fn do_get_table_types(
        &self,
        query: CommandGetTableTypes,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        let mut b = query.into_builder();
        b.append("TABLE");
        b.append("VIEW");
        one_batch(b.build())
    }

    async fn get_flight_info_tables(
        &self,
        query: CommandGetTables,
        request: Request<FlightDescriptor>,
    ) -> Result<Response<FlightInfo>, Status> {
        let schema = query.clone().into_builder().schema();
        metadata_info(&schema, query.as_any(), request.into_inner())
    }

    async fn do_get_tables(
        &self,
        query: CommandGetTables,
        _request: Request<Ticket>,
    ) -> Result<Response<DoGetStream>, Status> {
        let mut b = query.into_builder();
        for (name, kind, schema) in self.tables().await? {
            b.append(CATALOG, SCHEMA, name, kind, &schema)
                .map_err(|e| Status::internal(e.to_string()))?;
        }
        one_batch(b.build())
    }

    async fn do_action_fallback(
        &self,
        request: Request<Action>,
    ) -> Result<Response<<Self as FlightService>::DoActionStream>, Status> {
        let action = request.into_inner();
        if action.r#type != HEALTHZ {
            return Err(Status::invalid_argument(format!(
                "unknown action `{}` (this endpoint has `{HEALTHZ}` besides Flight SQL's)",
                action.r#type
            )));
        }
        let body = serde_json::to_vec(&self.health.report()).expect("health serialises");
        let result = arrow_flight::Result { body: body.into() };
        let out: Pin<Box<dyn futures::Stream<Item = Result<arrow_flight::Result, Status>> + Send>> =
            Box::pin(stream::once(async move { Ok(result) }));
        Ok(Response::new(out))
    }

    async fn list_custom_actions(&self) -> Option<Vec<Result<ActionType, Status>>> {
        Some(vec![Ok(ActionType {
            r#type: HEALTHZ.to_string(),
            description: "JSON: serving, the schedule, and how the last scheduled rebuild ended"
                .to_string(),
        })])
    }

    async fn register_sql_info(&self, _id: i32, _result: &SqlInfo) {}
}

#[cfg(test)]
mod tests {
    use super::*;
    use arrow_flight::FlightData;
    use raid_store::datafusion::execution::memory_pool::MemoryConsumer;
    use raid_store::deltalake::arrow::array::{ArrayRef, BinaryViewArray, Int64Array};
    use raid_store::deltalake::arrow::compute::concat_batches;
    use raid_store::session::ByteSize;

    /// `rows` frames of `size` bytes in one batch of view arrays, and that batch cut
    /// into zero-copy slices of `per` rows, as a scan hands them over: every slice
    /// shares all the frames' buffers.
    fn frame_slices(rows: usize, size: usize, per: usize) -> (RecordBatch, Vec<RecordBatch>) {
        let frames = BinaryViewArray::from_iter_values((0..rows).map(|i| vec![i as u8; size]));
        let steps = Int64Array::from_iter_values(0..rows as i64);
        let batch = RecordBatch::try_from_iter([
            ("step", Arc::new(steps) as ArrayRef),
            ("frame", Arc::new(frames) as ArrayRef),
        ])
        .unwrap();
        let slices = (0..rows)
            .step_by(per)
            .map(|at| batch.slice(at, per.min(rows - at)))
            .collect();
        (batch, slices)
    }

    /// The messages `encode` sends for `batches`, and the batches they decode to.
    async fn sent(schema: SchemaRef, batches: Vec<RecordBatch>) -> (Vec<usize>, RecordBatch) {
        let messages: Vec<FlightData> = encode(schema.clone(), batches, None)
            .into_inner()
            .try_collect()
            .await
            .unwrap();
        let sizes = messages
            .iter()
            .map(|m| m.data_header.len() + m.data_body.len())
            .collect();
        let data = stream::iter(messages.into_iter().map(Ok));
        let decoded: Vec<RecordBatch> =
            arrow_flight::decode::FlightRecordBatchStream::new_from_flight_data(data)
                .try_collect()
                .await
                .unwrap();
        (sizes, concat_batches(&schema, &decoded).unwrap())
    }

    #[tokio::test]
    async fn slices_of_frames_are_sent_compacted_in_bounded_messages() {
        // 64 frames of 200 kB, handed over as 8 slices of the batch that holds them.
        let (batch, slices) = frame_slices(64, 200_000, 8);
        let (sizes, decoded) = sent(batch.schema(), slices).await;
        assert_eq!(decoded, batch, "every row arrives as it was");
        let total: usize = sizes.iter().sum();
        let data = 64 * (200_000 + 8);
        assert!(
            total < data * 11 / 10,
            "{total} bytes sent for {data} bytes of rows: {sizes:?}"
        );
        assert!(
            sizes.iter().all(|s| *s <= MAX_MESSAGE_DATA + (64 << 10)),
            "a message over {MAX_MESSAGE_DATA} bytes: {sizes:?}"
        );
        assert!(
            sizes.len() > 3,
            "the 12.8 MB is cut into messages: {sizes:?}"
        );
    }

    #[tokio::test]
    async fn a_row_larger_than_a_message_goes_alone() {
        let (batch, slices) = frame_slices(3, MAX_MESSAGE_DATA + 1, 3);
        let (sizes, decoded) = sent(batch.schema(), slices).await;
        assert_eq!(decoded, batch);
        let batches: Vec<usize> = sizes.into_iter().filter(|s| *s > 1000).collect();
        assert_eq!(batches.len(), 3, "one message per row: {batches:?}");
        assert!(batches.iter().all(|s| *s < MAX_MESSAGE_DATA + (64 << 10)));
    }

    /// An endpoint over an empty store, each query bounded by `memory`.
    fn endpoint(memory: ByteSize) -> (tempfile::TempDir, SqlEndpoint) {
        let dir = tempfile::tempdir().unwrap();
        let store = Store::open(&dir.path().display().to_string()).unwrap();
        let limits = QueryLimits {
            memory: Some(memory),
            timeout: Some(std::time::Duration::from_secs(300)),
        };
        let health = Arc::new(Health::new(None));
        (dir, SqlEndpoint::new(store, limits, health, None))
    }

    /// A query whose result holds about 12 MB (12,000 strings of about 1 kB).
    const TWELVE_MB: &str =
        "SELECT repeat('x', 1000) || CAST(value AS VARCHAR) AS s FROM generate_series(1, 12000)";

    async fn rows(response: Response<DoGetStream>) -> usize {
        let data = response.into_inner().map_err(FlightError::from);
        let batches: Vec<RecordBatch> =
            arrow_flight::decode::FlightRecordBatchStream::new_from_flight_data(data)
                .try_collect()
                .await
                .unwrap();
        batches.iter().map(|b| b.num_rows()).sum()
    }

    #[tokio::test]
    async fn the_memory_limit_bounds_each_query_not_all_together() {
        let (_dir, endpoint) = endpoint(ByteSize(32 << 20));
        let q = |sql: &str| Statement::new(sql.to_string());
        // What other running queries hold in the session's pool (which every query
        // of a session drew from, before each had its own) leaves this one its limit.
        let ctx = endpoint.session().await.unwrap();
        let others = MemoryConsumer::new("other queries").register(&ctx.runtime_env().memory_pool);
        others.try_grow(24 << 20).unwrap();
        assert_eq!(
            rows(endpoint.execute(&q(TWELVE_MB)).await.unwrap()).await,
            12_000
        );
        drop(others);
        // Three results being sent at once hold 36 MB together, each 12 MB of its own;
        // a sort that fits the limit alone runs beside them.
        let mut held = Vec::new();
        for _ in 0..3 {
            held.push(endpoint.execute(&q(TWELVE_MB)).await.unwrap());
        }
        let sort = "SELECT repeat('x', 1000) || CAST(value AS VARCHAR) AS s \
                    FROM generate_series(1, 6000) ORDER BY s DESC";
        held.push(endpoint.execute(&q(sort)).await.unwrap());
        for (response, n) in held.into_iter().zip([12_000, 12_000, 12_000, 6_000]) {
            assert_eq!(rows(response).await, n);
        }
        // Alone, one query is still held to the limit.
        let over =
            "SELECT repeat('x', 1000) || CAST(value AS VARCHAR) FROM generate_series(1, 40000)";
        let e = endpoint.execute(&q(over)).await.err().unwrap();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.message().contains("memory limit of 32 MiB"), "{e}");
    }

    #[tokio::test]
    async fn total_memory_bounds_the_running_queries_together() {
        let (_dir, endpoint) = endpoint(ByteSize(32 << 20));
        let shared = SharedMemory::new(ByteSize(30 << 20));
        let endpoint = endpoint.with_shared_memory(Some(shared.clone()));
        let q = Statement::new(TWELVE_MB.to_string());
        let first = endpoint.execute(&q).await.unwrap();
        let second = endpoint.execute(&q).await.unwrap();
        let e = endpoint.execute(&q).await.err().unwrap();
        assert_eq!(e.code(), tonic::Code::ResourceExhausted, "{e}");
        assert!(e.message().contains("total memory of 30 MiB"), "{e}");
        // A result's memory returns once it is sent (or its client goes away).
        assert_eq!(rows(first).await, 12_000);
        drop(second);
        assert_eq!(shared.reserved(), 0);
        assert_eq!(rows(endpoint.execute(&q).await.unwrap()).await, 12_000);
    }

    #[tokio::test]
    async fn plans_are_kept_per_session_only() {
        let (first, second) = (SessionContext::new(), SessionContext::new());
        let df = first.sql("SELECT 1 AS one").await.unwrap();
        let mut cache = PlanCache::default();
        assert!(cache.get(&first, b"q").is_none());
        cache.put(&first, b"q".to_vec(), &df);
        let kept = cache.get(&first, b"q").expect("kept on its session");
        assert_eq!(kept.schema().field(0).name(), "one");
        assert!(cache.get(&first, b"other").is_none());
        assert!(
            cache.get(&second, b"q").is_none(),
            "a new session plans anew"
        );
        cache.put(&first, b"q".to_vec(), &df);
        assert!(
            cache.get(&second, b"q").is_none(),
            "a plan made on a replaced session is not kept"
        );
    }
}
