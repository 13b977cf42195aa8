"""The trajectory format: MCAP shards of protobuf steps and episodes (schema, writer, reader, recover)."""
