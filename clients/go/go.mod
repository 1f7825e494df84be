module mpcclient

go 1.22
