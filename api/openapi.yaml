openapi: 3.1.0
info:
  title: itdnet
  version: 0.1.0
  summary: LiDAR place recognition that keeps working in snow, fog and rain.
  description: |
    A vehicle sends one scan; the service restores it (LDR), describes it (LPR or Scan
    Context), looks it up in a map of described scans with poses, and answers with the top-k
    places and a match decision.

    Scans are sent as raw bytes: KITTI `.bin` (`application/octet-stream`, float32 x y z
    reflectance records; a Boreas lidar `.bin`, 24-byte x y z intensity laser time
    records, as `application/x-boreas`), PCD (`application/x-pcd`: ascii, binary or binary_compressed),
    PLY (`application/x-ply`: ascii or binary, the `vertex` element's x y z and intensity),
    or a NumPy `.npy` array of N x 4 float32 or float64 columns x y z intensity
    (`application/x-npy`, further columns dropped). Points with a NaN or infinite value
    (missing returns) are left out and counted in `dropped_points`. Raw records that begin
    with another format's signature (PCD, PLY, NumPy .npy, gzip, zstd) are refused with
    400 naming the format found. Write endpoints need
    a key with the `write` scope (which includes `read`); reads (listing and querying maps)
    need the `read` scope, unless the server runs with `--open-reads`. Keys go in
    `Authorization: Bearer <key>` and are made with `itdnet keys create`.

    While the server loads its maps and graphs, the map endpoints answer 503 with
    `Retry-After` (and `/readyz` says so). Uploads and queries pass a concurrency limit
    with a bounded queue: past it, 503 `overloaded` with `Retry-After`; a request past
    its deadline gets 504. A body whose declared `Content-Length` is over the endpoint's
    limit is refused with 413 before any of it is read; a body that arrives slower than the
    server's floor (32 kB/s after 5 s by default) is cut off with 408. An upload the full disk cannot
    take gets 507 `insufficient_storage` with `Retry-After` (nothing of it was stored).
    An error answer of an upload or a query closes the connection (`Connection: close`):
    its body may be unread. The `Bearer` scheme is case-insensitive; a query parameter that
    is not UTF-8 once percent-decoded is a 400.

    Every error is a JSON object `{code, message, field?}`; a full queue answers 503 with
    `Retry-After`. JSON bodies are read as their schemas say: a number with a zero fraction
    (`50.0`) is an integer, and an optional field is given or left out (a `null` in its
    place is refused with 422 naming it).
tags:
  - name: operations
    description: Liveness, readiness, metrics and this contract; no key needed.
  - name: maps
    description: Maps of described scans with poses.
  - name: scans
    description: A map's scans, with their poses; add, list, read back, delete.
  - name: queries
    description: Where a scan was taken.
servers:
  - url: http://127.0.0.1:8080
security:
  - bearer: []
paths:
  /healthz:
    get:
      operationId: health
      tags: [operations]
      summary: The process is up.
      security: []
      responses:
        "200":
          description: Alive.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
  /readyz:
    get:
      operationId: ready
      tags: [operations]
      summary: Graphs and maps are loaded; queries can be answered.
      security: []
      responses:
        "200":
          description: Ready.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Health"}
        "503":
          $ref: "#/components/responses/Error"
  /metrics:
    get:
      operationId: metrics
      tags: [operations]
      summary: Prometheus metrics (request and stage latency, answers' outcome, in-flight, queue depth, map sizes, rejections, build, process and disk).
      security: []
      responses:
        "200":
          description: Prometheus text exposition format.
          content:
            text/plain:
              schema: {type: string}
  /openapi.yaml:
    get:
      operationId: openapi
      tags: [operations]
      summary: This document.
      security: []
      responses:
        "200":
          description: OpenAPI 3.1.
          content:
            application/yaml:
              schema: {type: object, description: "the OpenAPI 3.1 document"}
  /ui:
    get:
      operationId: operatorPage
      tags: [operations]
      summary: The operator page (maps, a map's trajectory with the last queries, latency and match ratio); its data needs a read key.
      security: []
      responses:
        "200":
          description: An HTML page.
          content:
            text/html:
              schema: {type: string}
  /docs:
    get:
      operationId: apiReference
      tags: [operations]
      summary: This contract as a reference page (Redoc).
      security: []
      responses:
        "200":
          description: An HTML page.
          content:
            text/html:
              schema: {type: string}
  /assets/{path}:
    get:
      operationId: asset
      tags: [operations]
      summary: The pages' scripts, styles and vendored libraries.
      security: []
      parameters:
        - {name: path, in: path, required: true, schema: {type: string, enum: [ui.js, ui.css, uplot-1.6.32/uPlot.iife.min.js, uplot-1.6.32/uPlot.min.css, redoc-2.5.4/redoc.standalone.js]}}
      responses:
        "200":
          description: The file.
          content:
            text/javascript: {}
            text/css: {}
        "404": {$ref: "#/components/responses/Error"}
  /v1/maps:
    get:
      operationId: listMaps
      tags: [maps]
      summary: List maps.
      responses:
        "200":
          description: The maps.
          content:
            application/json:
              schema:
                type: object
                required: [maps]
                properties:
                  maps:
                    type: array
                    items: {$ref: "#/components/schemas/MapInfo"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      operationId: createMap
      tags: [maps]
      summary: Create a map.
      requestBody:
        required: true
        content:
          application/json:
            schema: {$ref: "#/components/schemas/NewMap"}
      responses:
        "201":
          description: Created.
          headers:
            Location:
              description: The new map's address, /v1/maps/{id}.
              schema: {type: string}
          content:
            application/json:
              schema: {$ref: "#/components/schemas/MapInfo"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      operationId: getMap
      tags: [maps]
      summary: One map.
      responses:
        "200":
          description: The map.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/MapInfo"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    delete:
      operationId: deleteMap
      tags: [maps]
      summary: Delete a map and all its scans.
      responses:
        "204":
          description: Deleted.
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}/calibration:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      operationId: calibrateMap
      tags: [maps]
      summary: Calibrate the map's own match threshold on its revisits.
      description: >-
        Searches each of the map's scans in the map as a query is searched, the scans of its
        own sequence within `exclude_recent` frames left out, and takes the farthest top-1
        distance at which the scans whose nearest place lies within `radius_m` (by the map's
        poses) keep `precision`; the threshold is recorded in the map and decides its queries
        from then on (`threshold_precision` of an answer). Uploads and queries go on
        meanwhile; one calibration runs at a time (409 while another does). A request whose
        client goes before the answer stops its calibration, recording nothing: a large map
        takes minutes (1-2 ms a scan for itdnet, 25-50 ms for Scan Context on two cores), so
        give the client a timeout to match. A DELETE of the map's calibration stops it too
        (409). An empty body asks the defaults. Refused with 409 for a map with fewer than 10 revisits, or a precision
        no threshold keeps on them.
      requestBody:
        required: false
        content:
          application/json:
            schema:
              type: object
              additionalProperties: false
              properties:
                precision: {type: number, exclusiveMinimum: 0, maximum: 1, default: 0.95, description: "the precision the threshold must keep on the map's revisits"}
                radius_m: {type: number, exclusiveMinimum: 0, default: 5, description: "a revisit's distance, metres"}
                exclude_recent: {type: integer, minimum: 0, maximum: 1000, default: 50, description: "scans of one sequence this many frames apart or fewer are no revisit (each search is that much deeper)"}
      responses:
        "200":
          description: The map's calibration, recorded.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/Calibration"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
    delete:
      operationId: clearCalibration
      tags: [maps]
      summary: Remove the map's own match threshold; its queries are decided by the descriptor's again.
      description: >-
        A calibration of the map that runs meanwhile is stopped first (its POST is answered
        409), so the map is left without one.
      responses:
        "204":
          description: Removed (or there was none).
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}/scans:
    parameters:
      - $ref: "#/components/parameters/MapId"
    get:
      operationId: listScans
      tags: [scans]
      summary: The map's scans' places, in the order they were added, a page at a time.
      parameters:
        - {name: after, in: query, schema: {type: integer, minimum: -9223372036854775808, maximum: 9223372036854775807}, description: "The previous page's `next`, or a kept `last` (absent: from the first scan)."}
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 10000, default: 1000}}
      responses:
        "200":
          description: A page of places.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/ScanPage"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    post:
      operationId: addScan
      tags: [scans]
      summary: Add one scan with its pose; idempotent by the client's frame id.
      description: |
        The body is the scan's bytes, with its frame id, pose and time as query parameters
        (many scans go to `addScanBatch`). Re-sending a frame id with the same scan is
        accepted and changes nothing; the same frame id with other contents is a 409, and
        so is a map described by other graphs than the server's (see `queryMap`). The
        response comes only after the scan is durable (it survives a crash of the server).
        Scans of an `itdnet` map are described by the LPR alone (map scans are the clean
        reference), those of an `itdnet-sc` map by the LPR and Scan Context; Scan Context
        maps need no graphs. A scan must fit the map's sensor and intensity scale (see
        `queryMap`). An unknown query parameter is a 400.
      parameters:
        - {name: frame_id, in: query, required: true, schema: {type: string, minLength: 1, maxLength: 200, examples: ["07/000000"]}, description: "The client's id for the scan."}
        - {name: pose, in: query, required: true, schema: {type: string, pattern: "^[-+]?([0-9]{1,15}(\\.[0-9]{0,15})?|\\.[0-9]{1,15})([eE][-+]?[0-9]{1,2})?(,[-+]?([0-9]{1,15}(\\.[0-9]{0,15})?|\\.[0-9]{1,15})([eE][-+]?[0-9]{1,2})?){11}(,0,0,0,1)?$", examples: ["1,0,0,0,0,1,0,0,0,0,1,0"]}, description: "12 or 16 comma-separated numbers, row-major 3x4 or 4x4 LiDAR-to-world (a 4x4's last row is 0 0 0 1)."}
        - {name: timestamp, in: query, schema: {type: number}, description: "Seconds."}
        - {name: sequence, in: query, schema: {type: string, maxLength: 200}}
        - {name: frame, in: query, schema: {type: integer, minimum: 0, maximum: 4294967295}}
        - $ref: "#/components/parameters/Sensor"
        - $ref: "#/components/parameters/IntensityScale"
        - $ref: "#/components/parameters/ContentEncoding"
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/x-pcd:
            schema: {type: string, format: binary}
          application/x-ply:
            schema: {type: string, format: binary}
          application/x-npy:
            schema: {type: string, format: binary}
          application/x-ros2-pointcloud2:
            schema: {type: string, format: binary}
            description: "A sensor_msgs/msg/PointCloud2 message serialized in CDR, as a ROS 2 bag stores it: read by its own field list (x, y, z; the first of intensity, reflectivity, reflectance, scalar_intensity, i)."
          application/x-boreas:
            schema: {type: string, format: binary}
            description: "A Boreas lidar .bin: float32 x y z intensity laser_id time records (24 bytes each); laser and time are dropped."
      responses:
        "200":
          description: The scan is stored (or was already).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/AddReport"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "408": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "504": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}/batches:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      operationId: addScanBatch
      tags: [scans]
      summary: Add many scans with their poses (a mapping run), stored all or none.
      description: |
        `multipart/form-data` with one part `manifest` (JSON: a list of `ScanMeta`, one per
        scan part, in order) followed by one part per scan. Each scan is judged as
        `addScan` judges one; a batch with a refused scan changes nothing, and the response
        comes only after every scan is durable. `sensor` and `intensity_scale` say what all
        its scans are; an unknown query parameter is a 400.
      parameters:
        - $ref: "#/components/parameters/Sensor"
        - $ref: "#/components/parameters/IntensityScale"
        - $ref: "#/components/parameters/ContentEncoding"
      requestBody:
        required: true
        content:
          multipart/form-data:
            schema:
              type: object
              required: [manifest]
              properties:
                manifest:
                  type: array
                  minItems: 1
                  items: {$ref: "#/components/schemas/ScanMeta"}
      responses:
        "200":
          description: Every scan is stored (or was already).
          content:
            application/json:
              schema: {$ref: "#/components/schemas/AddReport"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "408": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "504": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}/scans/{frame_id}:
    parameters:
      - $ref: "#/components/parameters/MapId"
      - {name: frame_id, in: path, required: true, schema: {type: string, minLength: 1, maxLength: 200, examples: ["07/000000"]}, description: "The scan's frame id, percent-encoded (a `/` as `%2F`)."}
    get:
      operationId: getScan
      tags: [scans]
      summary: One scan's place.
      responses:
        "200":
          description: The place.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/ScanPlace"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
    delete:
      operationId: deleteScan
      tags: [scans]
      summary: Remove one scan from the map.
      responses:
        "204":
          description: Removed.
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "507": {$ref: "#/components/responses/Error"}
  /v1/queries/recent:
    get:
      operationId: recentQueries
      tags: [queries]
      summary: The last answered queries (at most 200 kept, in memory), newest first.
      parameters:
        - {name: map, in: query, schema: {type: string}, description: "Only this map's."}
        - {name: limit, in: query, schema: {type: integer, minimum: 1, maximum: 200, default: 50}}
      responses:
        "200":
          description: The answers.
          content:
            application/json:
              schema:
                type: array
                items: {$ref: "#/components/schemas/RecentQuery"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
  /v1/maps/{id}/query:
    parameters:
      - $ref: "#/components/parameters/MapId"
    post:
      operationId: queryMap
      tags: [queries]
      summary: Where am I? One scan to the top-k places of a map.
      description: |
        `restore=auto` on an `itdnet` or `itdnet-sc` map (whose Scan Context half always
        sees the scan as it came) describes the scan as it came and, only when its nearest
        place is no match, restores it with the LDR and searches again, and the answer whose
        nearest place is nearer comes back; `restored` says which. `always` restores every query, `never` none. Scan Context maps are
        queried without restoration unless `restore=always` (then the scan is projected,
        restored and unprojected first; this needs the graphs' LDR: without one,
        `restore=always` is refused with 422 and `auto` describes the scan as it came). `descriptor` must be the
        map's own (a map has one descriptor, fixed at creation). For `itdnet` maps the
        distance is the euclidean distance of the unit descriptors (the manifest's
        threshold is on it); for Scan Context, its column-shift distance in [0, 1]; for
        `itdnet-sc`, Scan Context's distance plus half the learned descriptors' cosine
        distance, over the learned descriptor's 100 nearest map scans. A map described by
        other graphs than the server's (`MapInfo.graphs`) is a 409: descriptors of other
        graphs are not comparable (`itdnet map redescribe` describes a map that keeps its
        scans again).
      parameters:
        - {name: k, in: query, schema: {type: integer, minimum: 1, maximum: 100, default: 5}}
        - {name: restore, in: query, schema: {type: string, enum: [auto, always, never], default: auto}}
        - {name: descriptor, in: query, schema: {type: string, enum: [itdnet, scancontext, itdnet-sc]}, description: "Defaults to the map's descriptor."}
        - $ref: "#/components/parameters/Sensor"
        - $ref: "#/components/parameters/IntensityScale"
        - $ref: "#/components/parameters/ContentEncoding"
      requestBody:
        required: true
        content:
          application/octet-stream:
            schema: {type: string, format: binary}
          application/x-pcd:
            schema: {type: string, format: binary}
          application/x-ply:
            schema: {type: string, format: binary}
          application/x-npy:
            schema: {type: string, format: binary}
          application/x-ros2-pointcloud2:
            schema: {type: string, format: binary}
            description: "A sensor_msgs/msg/PointCloud2 message serialized in CDR, as a ROS 2 bag stores it: read by its own field list (x, y, z; the first of intensity, reflectivity, reflectance, scalar_intensity, i)."
          application/x-boreas:
            schema: {type: string, format: binary}
            description: "A Boreas lidar .bin: float32 x y z intensity laser_id time records (24 bytes each); laser and time are dropped."
      responses:
        "200":
          description: The places, nearest first.
          content:
            application/json:
              schema: {$ref: "#/components/schemas/QueryAnswer"}
        "400": {$ref: "#/components/responses/Error"}
        "401": {$ref: "#/components/responses/Error"}
        "403": {$ref: "#/components/responses/Error"}
        "404": {$ref: "#/components/responses/Error"}
        "408": {$ref: "#/components/responses/Error"}
        "409": {$ref: "#/components/responses/Error"}
        "413": {$ref: "#/components/responses/Error"}
        "415": {$ref: "#/components/responses/Error"}
        "422": {$ref: "#/components/responses/Error"}
        "503": {$ref: "#/components/responses/Error"}
        "504": {$ref: "#/components/responses/Error"}
components:
  securitySchemes:
    bearer:
      type: http
      scheme: bearer
  parameters:
    ContentEncoding:
      name: Content-Encoding
      in: header
      required: false
      schema: {type: string, enum: [gzip, zstd, identity]}
      description: "A compressed body (a scan, or a whole multipart batch), inflated to at most the route's body limit (413 past it); another encoding is a 415 naming content-encoding."
    Sensor:
      name: sensor
      in: query
      required: false
      schema: {type: string, enum: [hdl64, os1-64, vls128, hdl32, vlp16], examples: [hdl64]}
      description: "The sensor that took the scan, when not the map's: another sensor is a 422 (its beams and field are not the map's). A stated sensor brings its intensity scale (1 for hdl64, 255 for the 8-bit intensities of os1-64, vls128, hdl32 and vlp16) unless intensity_scale is given."
    IntensityScale:
      name: intensity_scale
      in: query
      required: false
      schema: {type: number, minimum: 0.000001, maximum: 1000000000, examples: [1, 255]}
      description: "The full scale of the scan's intensities, when not the map's: rescaled to the map's (`scan.rescaled` says so). A scan that states neither this nor its sensor and whose intensities pass the map's full scale is a 422 naming intensity_scale, never clamped in silence."
    MapId:
      name: id
      in: path
      required: true
      schema: {type: string, pattern: "^[A-Za-z0-9_-]{1,64}$"}
  responses:
    Error:
      description: An error, with what and where.
      content:
        application/json:
          schema: {$ref: "#/components/schemas/Error"}
  schemas:
    Error:
      type: object
      required: [code, message]
      properties:
        code: {type: string, examples: [bad_request, unauthorized, forbidden, not_found, method_not_allowed, too_slow, conflict, too_large, unsupported_media_type, invalid, overloaded, unavailable, timeout, insufficient_storage, internal]}
        message: {type: string}
        field: {type: string, description: "The request field the error is about, when there is one."}
    Health:
      type: object
      required: [status]
      properties:
        status:
          type: string
          description: "`ok` (healthz); `ready`, or `degraded` when the last upload found the disk full (readyz)"
        maps: {type: integer}
        models: {type: string}
        open_reads: {type: boolean, description: "Whether reads need no key (readyz)."}
        graphs:
          type: object
          description: The graphs served (readyz, on a server with graphs).
          properties:
            preset: {type: string}
            sensor: {type: string, description: "The sensor the graphs' projection is for (hdl64, os1-64, vls128, hdl32, vlp16)."}
            intensity_scale: {type: number}
            ldr_sha256: {type: string}
            lpr_sha256: {type: string}
        storage:
          type: string
          description: present when degraded, says why
        maps_of_other_graphs:
          type: array
          description: "Maps described by other graphs than the served ones, refused for search and upload (readyz; absent when none)."
          items:
            type: object
            required: [id, graphs]
            properties:
              id: {type: string}
              graphs: {type: [string, "null"], description: "the sha256 of the graph that described the map"}
    NewMap:
      type: object
      required: [id]
      additionalProperties: false
      properties:
        id: {type: string, pattern: "^[A-Za-z0-9_-]{1,64}$"}
        descriptor: {type: string, enum: [itdnet, scancontext, itdnet-sc], default: itdnet, description: "itdnet and itdnet-sc need the server's graphs (itdnet-sc, graphs with its calibrated threshold: a 409 naming descriptor otherwise)."}
        index: {type: string, pattern: "^(auto|Flat|IDMap2,Flat|HNSW([4-9]|[1-9][0-9]|1[01][0-9]|12[0-8])|IVF([1-9][0-9]{0,3}|[1-5][0-9]{4}|6[0-4][0-9]{3}|65[0-4][0-9]{2}|655[0-2][0-9]|6553[0-6]),Flat)$", description: "faiss index: auto (the default: exact below 20,000 scans, IVF with exact lists above, its lists and nprobe growing with the map, rebuilt as it grows), Flat (exact), HNSW<M> (M 4..=128) or IVF<n>,Flat (n 1..=65536: searched exactly until the map holds n scans, then trained on all of them).", examples: ["auto", "Flat", "HNSW32", "IVF1024,Flat"]}
        keep_scans: {type: boolean, default: false, description: "Keep each uploaded scan's points (zstd, about 1.8 MB a KITTI scan), so that `itdnet map redescribe` can describe the map again when new graphs ship."}
        sensor: {type: string, enum: [hdl64, os1-64, vls128, hdl32, vlp16], default: hdl64, description: "The sensor of the map's scans; the learned descriptors project them with its field of view into the graphs' image."}
        intensity_scale: {type: number, minimum: 0.000001, maximum: 1000000000, examples: [1, 255], description: "The full scale of the map's scans' intensities; by default the sensor's (1 for hdl64's reflectance, 255 for os1-64, vls128, hdl32 and vlp16)."}
    MapInfo:
      type: object
      required: [id, descriptor, dim, index, index_in_use, scans, graphs, keep_scans, sensor, intensity_scale, calibration]
      properties:
        id: {type: string}
        descriptor: {type: string}
        dim: {type: integer}
        index: {type: string, description: "as created: auto, Flat, HNSW<M> or IVF<n>,Flat"}
        index_in_use: {type: string, description: "the faiss index searched now and its search parameters (auto's choice for the map's size); `unavailable: REASON` for a map whose index could not be rebuilt (its queries and uploads answer 503)", examples: ["IDMap2,Flat", "IVF512,Flat nprobe=32"]}
        scans: {type: integer}
        graphs: {type: [string, "null"], description: "the sha256 of the graph (the LPR) that described the map's scans; null for Scan Context, and for a map made before maps recorded it"}
        keep_scans: {type: boolean, description: "whether the map keeps its scans' points"}
        sensor: {type: string, enum: [hdl64, os1-64, vls128, hdl32, vlp16], description: "the sensor of its scans"}
        intensity_scale: {type: number, description: "the full scale of its scans' intensities"}
        calibration:
          description: "the map's own match threshold, calibrated on its revisits (POST /v1/maps/{id}/calibration, or `itdnet map calibrate` with the service stopped); null: its queries are decided by the descriptor's threshold"
          oneOf:
            - {type: "null"}
            - {$ref: "#/components/schemas/Calibration"}
    Calibration:
      type: object
      required: [threshold, precision, recall, revisits, radius_m, exclude_recent]
      properties:
        threshold: {type: number, description: "top-1 distances at or below it are a match"}
        precision: {type: number, description: "the precision it keeps on the map's revisits"}
        recall: {type: number, description: "the share of the map's revisits answered right within it"}
        revisits: {type: integer, description: "the map's scans with a revisit in it"}
        radius_m: {type: number, description: "a revisit's distance, metres"}
        exclude_recent: {type: integer, description: "scans of one sequence this many frames apart or fewer are no revisit"}
    ScanMeta:
      type: object
      required: [frame_id, pose]
      properties:
        frame_id: {type: string, minLength: 1, maxLength: 200, examples: ["07/000005"]}
        pose:
          description: Row-major 3x4 or 4x4 LiDAR-to-world (12 numbers, or 16 whose last row is 0 0 0 1).
          examples: [[1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0]]
          oneOf:
            - {type: array, items: {type: number}, minItems: 12, maxItems: 12}
            - type: array
              minItems: 16
              maxItems: 16
              prefixItems: [{type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {type: number}, {const: 0}, {const: 0}, {const: 0}, {const: 1}]
              items: false
        timestamp: {type: number}
        sequence: {type: string, maxLength: 200}
        frame: {type: integer, minimum: 0, maximum: 4294967295}
        format: {type: string, enum: [kitti, pcd, ply, npy, pointcloud2, boreas], default: kitti, description: "the scan part's format (pointcloud2: a CDR-serialized sensor_msgs/msg/PointCloud2; boreas: a Boreas lidar .bin)"}
      additionalProperties: false
    AddReport:
      type: object
      required: [added, unchanged]
      properties:
        added: {type: integer}
        unchanged: {type: integer}
        dropped_points: {type: integer, minimum: 1, description: "Points left out for a NaN or infinite value (missing returns of an organized cloud), over the scans sent; absent when none was."}
    Place:
      type: object
      required: [frame_id, pose, distance]
      properties:
        frame_id: {type: string}
        sequence: {type: string}
        frame: {type: integer}
        timestamp: {type: number}
        pose:
          type: array
          items: {type: number}
          minItems: 16
          maxItems: 16
        distance: {type: number}
        yaw_deg: {type: number, description: "The rotation about z, degrees counter-clockwise in (-180, 180], that takes the place's scan onto the query's: from Scan Context's column shift (6 deg), or from the learned grid's sector shift (5.625 deg) for graphs with a grid, the shipped ones. Absent where the descriptor cannot tell (graphs without a grid)."}
    ScanPlace:
      type: object
      required: [frame_id, sequence, frame, timestamp, pose]
      properties:
        frame_id: {type: string}
        sequence: {type: string}
        frame: {type: integer}
        timestamp: {type: number}
        pose:
          type: array
          items: {type: number}
          minItems: 16
          maxItems: 16
          description: Row-major 4x4 LiDAR-to-world.
    ScanPage:
      type: object
      required: [scans]
      properties:
        scans:
          type: array
          items: {$ref: "#/components/schemas/ScanPlace"}
        next: {type: integer, description: "The `after` of the next page; absent on the last page."}
        last: {type: integer, description: "The `after` that lists only scans added after this page's (absent when the page is empty): a client that keeps it fetches just the new scans later."}
    RecentQuery:
      type: object
      required: [time, map, match, ms]
      properties:
        time: {type: number, description: "When it was answered, seconds since the Unix epoch."}
        map: {type: string}
        match: {type: boolean}
        frame_id: {type: string, description: "The nearest place's frame id (absent for an empty map)."}
        position:
          type: array
          items: {type: number}
          minItems: 3
          maxItems: 3
          description: The nearest place's x, y, z.
        distance: {type: number}
        ms: {type: number, description: "The server's time on the query (the stages' sum), milliseconds."}
    QueryAnswer:
      type: object
      required: [places, match, threshold, timings_ms, scan]
      properties:
        map: {type: string}
        scan:
          type: object
          required: [sensor, intensity_scale, rescaled]
          additionalProperties: false
          description: How the scan was read.
          properties:
            sensor: {type: string, enum: [hdl64, os1-64, vls128, hdl32, vlp16]}
            intensity_scale: {type: number, description: "the full scale its intensities were read with"}
            rescaled: {type: boolean, description: "whether its intensities were rescaled to the map's scale"}
        places:
          type: array
          items: {$ref: "#/components/schemas/Place"}
        match: {type: boolean, description: "Whether the nearest place is within the threshold."}
        threshold: {type: number}
        threshold_precision:
          type: number
          description: >-
            For a map calibrated on its own revisits (`calibration` of the map), the precision
            it was calibrated at there; else, for ITDNet maps, the share of accepted top-1
            matches that were right on held-out data at this threshold (the manifest's
            match_precision, or fusion_precision for itdnet-sc); absent when the graphs'
            threshold was set by hand.
        restored: {type: boolean, description: "Whether the answer is that of the scan restored by the LDR (restore=auto restores only a scan that found no match as it came, and answers restored where that brings its nearest place nearer)."}
        dropped_points: {type: integer, minimum: 1, description: "Points of the scan left out for a NaN or infinite value (missing returns of an organized cloud); absent when none was."}
        descriptor: {type: string}
        timings_ms:
          type: object
          description: "Per stage, milliseconds: decode, project, ldr (when the LDR ran: under restore=auto, for every scan without a match as it came, whether or not its answer was kept), lpr (itdnet) or describe (Scan Context), search; a query restored under restore=auto adds both passes' lpr and search."
          additionalProperties: {type: number}
