"""The few bucket operations the scale tests need, run inside the test's network namespace (boto3):
    s3_tool.py ENDPOINT mb BUCKET | get s3://BUCKET/PREFIX DIR | ls s3://BUCKET/PREFIX | rm s3://BUCKET/KEY...
"""

import sys
from pathlib import Path

import boto3


def split(url: str) -> tuple[str, str]:
    bucket, _, key = url.removeprefix("s3://").partition("/")
    return bucket, key


def keys(client, bucket: str, prefix: str) -> list[str]:
    out = []
    for page in client.get_paginator("list_objects_v2").paginate(Bucket=bucket, Prefix=prefix):
        out.extend(obj["Key"] for obj in page.get("Contents", []))
    return sorted(out)


def main(endpoint: str, verb: str, *args: str) -> None:
    client = boto3.client("s3", endpoint_url=endpoint)
    if verb == "mb":
        client.create_bucket(Bucket=args[0])
    elif verb == "get":
        bucket, prefix = split(args[0])
        prefix = prefix.rstrip("/") + "/"
        for key in keys(client, bucket, prefix):
            dest = Path(args[1], key[len(prefix) :])
            dest.parent.mkdir(parents=True, exist_ok=True)
            client.download_file(bucket, key, str(dest))
    elif verb == "ls":
        bucket, prefix = split(args[0])
        print("\n".join(keys(client, bucket, prefix)))
    elif verb == "rm":
        for url in args:
            bucket, prefix = split(url)
            for key in keys(client, bucket, prefix):
                client.delete_object(Bucket=bucket, Key=key)
    else:
        sys.exit(f"unknown verb {verb}")


if __name__ == "__main__":
    main(*sys.argv[1:])
