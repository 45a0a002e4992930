"""What each task does, as plain functions of (context, ids): the tasks module only wraps them."""
